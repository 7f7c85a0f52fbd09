"""``estrip-app`` as a user runs it: a real process, real signals, real HTTP."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from estrip_app.server import AppConfig, EstripApp
from estrip_core import load_scene, run_scene

from ..core.test_robot_files import write_arm, write_srdf
from .viser_ws import ViserClient


def start_cli(*args: str) -> tuple[subprocess.Popen, str]:
    """Start ``estrip-app`` and return it with the URL it printed."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "estrip_app.main", "--port", "0", "--light", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    deadline = time.monotonic() + 60
    assert proc.stdout is not None
    for line in proc.stdout:
        m = re.search(r"open (http://\S+) in a browser", line)
        if m:
            return proc, m.group(1)
        if time.monotonic() > deadline:
            break
    proc.kill()
    raise AssertionError("estrip-app never printed its address")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_cli_serves_and_stops_cleanly_on_signal(sig):
    proc, url = start_cli()
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200
            assert b"<html" in r.read(2000).lower()
        with ViserClient(url) as c:  # the scene is there without any browser having been waited for
            c.wait_for(lambda c: c.node("/strip/lines") and c.node("/robot/0"), 15)
        t = time.monotonic()
        proc.send_signal(sig)
        code = proc.wait(timeout=5)
        took = time.monotonic() - t
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 0
    assert took < 2.0, f"stopping took {took:.2f} s"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--scene", "no/such/scene.json"], "cannot read scene"),
        (["--robot", "no_such_robot"], "unknown robot"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(args, message, tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "estrip_app.main", "--port", "0", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0].lower(), r.stderr
    assert "Traceback" not in r.stderr


def test_cli_malformed_scene_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"robot": "mobile_ur5", "path": [[0] * 9], "bogus": 1}))
    r = subprocess.run(
        [sys.executable, "-m", "estrip_app.main", "--port", "0", "--scene", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr and "bogus" in r.stderr


def test_saved_scene_replays_headless_and_opens_in_the_app(make_app, tmp_path):
    app = make_app()
    app.inbox.move_obstacle("ball", (1.5, 0.35, 0.8), (1.0, 0.0, 0.0, 0.0))
    app.inbox.set_param("k_r", 2.0)
    path = tmp_path / "found.json"
    path.write_text(json.dumps(app.panel.current_scene().to_dict()))
    scene = load_scene(path)
    assert scene.params.k_r == 2.0
    from dataclasses import replace

    result = run_scene(replace(scene, duration=0.2))  # `estrip run` takes the file
    assert result["summary"]["steps"] == 10
    again = make_app(scene=str(path))
    ball = next(o for o in again.inbox.snapshot().obstacles if o.name == "ball")
    assert list(ball.position) == [1.5, 0.35, 0.8]


def test_start_and_stop_in_process_are_quick():
    app = EstripApp(AppConfig(port=0, light_geometry=True)).start()
    try:
        assert app.port > 0 and app.wait_ready(20)
    finally:
        t = time.monotonic()
        app.stop()
    assert not app.loop.running and not app.publisher._thread.is_alive()
    assert time.monotonic() - t < 2.0


def test_importing_estrip_core_does_not_import_viser():
    code = "import sys, estrip_core; from estrip_core import run_scene; print('viser' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=os.environ)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_sigterm_during_a_robot_load_still_stops_within_2s():
    proc, url = start_cli()
    try:
        with ViserClient(url) as c:
            c.wait_for(lambda c: c.gui, 15)
            c.set_gui("robot", "panda")  # a first load in this process: meshes, spines, hulls
            time.sleep(0.2)
            t = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            code = proc.wait(timeout=10)
            took = time.monotonic() - t
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 0 and took < 2.0, f"exit {code} after {took:.2f} s"


def _listeners(port: int) -> set[str]:
    """Local addresses (hex, as /proc/net/tcp{,6} write them) listening on ``port``."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in list(f)[1:]:
                local, state = line.split()[1], line.split()[3]
                address, hex_port = local.rsplit(":", 1)
                if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
                    out.add(address)
    return out


def test_the_default_bind_is_loopback_only():
    from estrip_app.main import parse_args

    assert parse_args([]).host == "127.0.0.1" and AppConfig().host == "127.0.0.1"
    app = EstripApp(AppConfig(port=0, light_geometry=True)).start()
    try:
        assert _listeners(app.port) == {"0100007F"}  # 127.0.0.1 only: no 0.0.0.0, no ::
    finally:
        app.stop()


def test_the_port_defaults_to_estrip_port(monkeypatch):
    """ESTRIP_PORT is the port the Docker image's HEALTHCHECK probes: estrip-app serves there
    unless --port says otherwise."""
    from estrip_app.main import parse_args

    monkeypatch.delenv("ESTRIP_PORT", raising=False)
    assert parse_args([]).port == 8080
    monkeypatch.setenv("ESTRIP_PORT", "9123")
    assert parse_args([]).port == 9123
    assert parse_args(["--port", "9000"]).port == 9000  # an explicit --port wins
    monkeypatch.setenv("ESTRIP_PORT", "")
    assert parse_args([]).port == 8080


@pytest.mark.parametrize("value", ["http", "-1", "65536", "80.5", "٨٠"])
def test_a_bad_estrip_port_is_a_clear_error_and_exit_2(value):
    r = subprocess.run(
        [sys.executable, "-m", "app.main"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).resolve().parents[2],
        env={**os.environ, "ESTRIP_PORT": value},
    )
    assert r.returncode == 2, r.stderr
    assert f"ESTRIP_PORT must be a port number in 0..65535, got {value!r}" in r.stderr
    assert "Traceback" not in r.stderr and "open http" not in r.stdout


def test_the_app_serves_on_estrip_port():
    """The real command with only ESTRIP_PORT set: it listens there (as in the container)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.main", "--light"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
        env={**os.environ, "ESTRIP_PORT": str(port)},
    )
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if "open http" in line:
                assert f"http://127.0.0.1:{port}" in line, line
                break
        else:
            raise AssertionError("estrip-app never printed its address")
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


# -- a user's robot: --robot PATH.urdf ------------------------------------------------------------
def test_cli_runs_a_robot_from_its_urdf_and_srdf_with_a_default_plan(tmp_path):
    urdf = write_arm(tmp_path)
    srdf = write_srdf(tmp_path / "arm.srdf", [("link1", "link3")])
    args = ["--robot", str(urdf), "--srdf", str(srdf), "--tool", "tool", "--package-dir", str(tmp_path)]
    proc, url = start_cli(*args, "--no-animate")
    try:
        with ViserClient(url) as c:
            # The arm's four collision bodies (light geometry), the strip, and its label as the robot.
            c.wait_for(
                lambda c: len([n for n in c.nodes if n.startswith("/robot/")]) == 4 and c.node("/strip/lines"), 30
            )
            c.wait_for(lambda c: c.gui_by_label_or_none("robot") and c.gui_by_label("robot")["value"] == "arm", 10)
            assert "arm" in c.gui_by_label("robot")["props"]["options"]
            c.wait_for(lambda c: 'data-status="valid"' in c.html(), 20)

            def swept(c) -> float:  # the default plan of a fixed arm: its first joint sweeps 2 rad
                p = _strip(c).reshape(-1, 3)
                far = np.hypot(p[:, 0], p[:, 1]) > 0.05
                return float(np.ptp(np.arctan2(p[far, 1], p[far, 0]))) if far.any() else 0.0

            c.wait_for(lambda c: swept(c) > 1.5, 10)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_cli_puts_a_urdf_robot_on_the_mobile_base(tmp_path):
    proc, url = start_cli("--robot", str(write_arm(tmp_path)), "--mobile", "--no-animate")
    try:
        with ViserClient(url) as c:
            c.wait_for(
                lambda c: c.gui_by_label_or_none("robot") and c.gui_by_label("robot")["value"] == "mobile_arm", 30
            )
            c.wait_for(lambda c: len([n for n in c.nodes if n.startswith("/robot/")]) == 5, 10)  # and the base box
            c.wait_for(lambda c: np.ptp(_strip(c)[:, :, 0]) > 2.5, 10)  # the base drives 3 m
    finally:
        proc.kill()
        proc.wait(5)


def _strip(c: ViserClient) -> np.ndarray:
    """The strip's lines as the client has them, (N, 2, 3) [m]."""
    return np.asarray(c.node("/strip/lines")["props"]["points"], float).reshape(-1, 2, 3)


def _bad_cli(tmp_path: Path, case: str) -> tuple[list[str], str]:
    """Arguments that must be refused, and a word the one error line names."""
    urdf = write_arm(tmp_path)
    if case == "missing urdf":
        return ["--robot", str(tmp_path / "nope.urdf")], "nope.urdf"
    if case == "malformed xml":
        urdf.write_text(urdf.read_text()[:-20])
        return ["--robot", str(urdf)], "malformed xml"
    if case == "no collision geometry":
        urdf.write_text('<?xml version="1.0"?><robot name="x"><link name="a"/></robot>')
        return ["--robot", str(urdf)], "no collision geometry"
    if case == "unknown tool frame":
        return ["--robot", str(urdf), "--tool", "gripper"], "gripper"
    if case == "srdf names an unknown link":
        return ["--robot", str(urdf), "--srdf", str(write_srdf(tmp_path / "a.srdf", [("link1", "elbow")]))], "elbow"
    if case == "missing srdf":
        return ["--robot", str(urdf), "--srdf", str(tmp_path / "none.srdf")], "none.srdf"
    if case == "package dir not a directory":
        return ["--robot", str(urdf), "--package-dir", str(tmp_path / "nowhere")], "nowhere"
    raise AssertionError(case)


@pytest.mark.parametrize(
    "case",
    [
        "missing urdf",
        "malformed xml",
        "no collision geometry",
        "unknown tool frame",
        "srdf names an unknown link",
        "missing srdf",
        "package dir not a directory",
    ],
)
def test_cli_bad_robot_files_are_one_line_and_exit_2(tmp_path, case):
    args, needle = _bad_cli(tmp_path, case)
    r = subprocess.run(
        [sys.executable, "-m", "estrip_app.main", "--port", "0", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("estrip-app: ") and needle in lines[0].lower(), r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""  # refused before anything listens


def test_cli_robot_file_options_need_a_urdf():
    r = subprocess.run(
        [sys.executable, "-m", "estrip_app.main", "--port", "0", "--robot", "ur5", "--mobile"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "--robot PATH.urdf" in r.stderr and "Traceback" not in r.stderr
