"""Replays in the app, through a headless websocket client: the timeline slider moves the robot to
each step's configuration (checked against Pinocchio's forward kinematics of the step's
``robot_q``), play/pause, refused drags, shipped and uploaded results, bad results refused cleanly."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import uuid
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from estrip_app.replay_panel import MAX_UPLOAD_BYTES
from estrip_core import load_scene, run_scene, shipped_results, shipped_scenes
from estrip_core.obstacles import wxyz_to_matrix

from .conftest import strip_points, wait_until
from .test_cli import start_cli
from .viser_ws import ViserClient

ROOT = Path(__file__).resolve().parents[2]
MOVING = shipped_results()["execute_moving"]  # the robot drives along its strip: every step a new pose


def upload(c: ViserClient, name: str, data: bytes, declared: int | None = None, part: int = 1 << 20) -> str:
    """What a browser sends for a file picked in the result upload button."""
    button = c.gui_by_label("open a saved result")["uuid"]
    transfer = uuid.uuid4().hex
    parts = [data[i : i + part] for i in range(0, len(data), part)]
    c.send(
        {
            "type": "FileTransferStartUpload",
            "source_component_uuid": button,
            "transfer_uuid": transfer,
            "filename": name,
            "mime_type": "application/json",
            "part_count": len(parts),
            "size_bytes": len(data) if declared is None else declared,
        }
    )
    for i, p in enumerate(parts):
        c.send(
            {
                "type": "FileTransferPart",
                "source_component_uuid": button,
                "transfer_uuid": transfer,
                "part_index": i,
                "content": p,
            }
        )
    return transfer


def robot_poses(c: ViserClient, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The streamed poses of the robot's meshes /robot/0 .. /robot/n-1: positions (n, 3), wxyz (n, 4)
    (a pose never sent is a scene node's default: the origin, no rotation)."""
    pos, rot = [], []
    for i in range(n):
        node = c.node(f"/robot/{i}")
        if node is None:
            return None
        pos.append(np.asarray(node.get("position", (0.0, 0.0, 0.0)), float))
        rot.append(np.asarray(node.get("wxyz", (1.0, 0.0, 0.0, 0.0)), float))
    return np.array(pos), np.array(rot)


def fk_poses(robot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinocchio's placements of the robot's collision geometry at ``q``: positions (G, 3), rotations (G, 3, 3)."""
    model, gm = robot.model, robot.collision_model
    data, gd = model.createData(), gm.createData()
    pin.forwardKinematics(model, data, np.asarray(q, float))
    pin.updateGeometryPlacements(model, data, gm, gd)
    return np.array([m.translation for m in gd.oMg]), np.array([m.rotation for m in gd.oMg])


def at_configuration(c: ViserClient, robot, q: np.ndarray, tol: float = 1e-4) -> bool:
    """Whether the client's robot meshes stand where forward kinematics puts them at ``q``."""
    want_p, want_R = fk_poses(robot, q)
    got = robot_poses(c, len(want_p))
    if got is None:
        return False
    got_R = np.array([wxyz_to_matrix(w / np.linalg.norm(w)) for w in got[1]])
    return bool(np.allclose(got[0], want_p, atol=tol) and np.allclose(got_R, want_R, atol=tol))


def badge(c: ViserClient) -> str:
    return c.html()


def markdown(c: ViserClient) -> str:
    """The text of every markdown component, joined."""
    return "\n".join(g["props"].get("_markdown", "") for g in c.gui.values() if g["type"] == "GuiMarkdownMessage")


@pytest.fixture
def replay_app(make_app):
    return make_app(replay=str(MOVING))


@pytest.fixture
def replay_client(replay_app):
    with ViserClient(replay_app.url) as c:
        c.wait_for(lambda c: c.gui_by_label_or_none("step") and c.node("/robot/0") and c.node("/strip/lines"), 15)
        yield c


def test_the_slider_moves_the_robot_to_each_steps_configuration(replay_app, replay_client):
    c = replay_client
    doc = json.loads(MOVING.read_text())
    robot = replay_app.feed.latest.robot
    assert replay_app.feed.replay is not None and replay_app.loop.paused
    n = len(doc["steps"])
    c.wait_for(lambda c: c.gui_by_label("step")["props"]["max"] == n - 1, 5)
    qs = [np.asarray(doc["steps"][k]["robot_q"]) for k in (0, 30, n - 1)]
    assert np.linalg.norm(qs[1][:2] - qs[0][:2]) > 0.3  # the base drove between them: a real move
    c.wait_for(lambda c: at_configuration(c, robot, qs[0]), 10)
    for k, q in zip((30, n - 1, 7), (qs[1], qs[2], np.asarray(doc["steps"][7]["robot_q"])), strict=True):
        c.set_gui("step", k)
        c.wait_for(lambda c, q=q: at_configuration(c, robot, q), 10)
        c.wait_for(lambda c, k=k: f'data-step="{k}"' in badge(c), 5)
        step = doc["steps"][k]
        assert f'data-status="{step["status"]}"' in badge(c)
        state = replay_app.publisher.last_published.state
        np.testing.assert_array_equal(state.configurations, step["configurations"])
        # The strip drawn is the step's: its joint frames joined across its configurations.
        J = state.joint_positions.shape[1]
        c.wait_for(lambda c, s=state, J=J: len(strip_points(c)) == (s.n_configs - 1) * J, 5)
        np.testing.assert_allclose(strip_points(c)[:J, 0], state.joint_positions[0], atol=1e-5)
        c.wait_for(lambda c, s=step: f"{s['min_clearance'] * 100:.1f} cm" in markdown(c), 5)
    # The step shown is one point on the run's plot.
    plot = next(g for g in c.gui.values() if g["type"] == "GuiUplotMessage" and len(g["props"]["data"]) == 5)
    c.wait_for(lambda c: np.isfinite(np.asarray(plot["props"]["data"][3], float)).sum() == 1, 5)
    data = plot["props"]["data"]
    marked = np.flatnonzero(np.isfinite(np.asarray(data[3], float)))
    assert len(marked) == 1 and np.isclose(np.asarray(data[0])[marked[0]], doc["steps"][7]["t"])


def test_play_runs_the_timeline_and_pause_holds_it(replay_app, replay_client):
    c = replay_client
    feed = replay_app.feed
    c.set_gui("speed", "5×")
    c.set_gui("play replay", True)
    wait_until(lambda: feed.latest.replay.index >= 10, 10)
    c.wait_for(lambda c: c.gui_by_label_or_none("pause replay"), 5)
    c.set_gui("pause replay", True)
    wait_until(lambda: not feed.latest.replay.playing, 5)
    held = feed.latest.replay.index
    time.sleep(0.5)
    assert feed.latest.replay.index == held
    # Played to the end, it stops there; play again starts from the first step.
    c.set_gui("step", feed.replay.n_steps - 3)
    c.wait_for(lambda c: c.gui_by_label_or_none("play replay"), 5)
    c.set_gui("play replay", True)
    wait_until(lambda: feed.latest.replay.index == feed.replay.n_steps - 1 and not feed.latest.replay.playing, 10)
    c.wait_for(lambda c: c.gui_by_label_or_none("play replay"), 5)
    c.set_gui("play replay", True)
    wait_until(lambda: feed.latest.replay.index < 10, 5)
    assert replay_app.publisher.errors == 0 and feed.replay.running


def test_an_obstacle_of_a_replay_cannot_be_dragged(replay_app, replay_client):
    c = replay_client
    live_before = replay_app.inbox.snapshot()
    box = next(o for o in replay_app.feed.latest.obstacles if o.shape == "box")
    c.drag(f"/obstacles/{box.name}", (0.0, 0.0, 3.0))
    c.wait_for(lambda c: any(n["title"] == "a replay" for n in c.notifications()), 5)
    c.wait_for(lambda c: np.allclose(c.node(f"/obstacles/{box.name}").get("position", np.zeros(3)), box.position), 5)
    assert replay_app.inbox.snapshot() is live_before  # the live world is untouched


def test_a_shipped_result_opens_from_the_live_app_and_back_to_live_resumes(app, client):
    c = client
    assert app.feed.replay is None
    seq = app.loop.latest.seq
    c.set_gui("shipped result", "crossing")
    c.wait_for(lambda c: 'data-step="0"' in badge(c), 15)
    assert app.loop.paused
    folders = {g["props"]["label"]: g for g in c.gui.values() if g["type"] == "GuiFolderMessage"}
    c.wait_for(lambda c: not folders["Gains"]["props"]["visible"] and folders["Display"]["props"]["visible"], 5)
    paused_at = app.loop.latest.seq
    time.sleep(0.3)
    assert app.loop.latest.seq == paused_at  # the live loop does nothing meanwhile
    c.set_gui("back to live", True)
    wait_until(lambda: app.feed.replay is None and app.loop.latest.seq > max(seq, paused_at) + 10, 10)
    c.wait_for(lambda c: folders["Gains"]["props"]["visible"] and not c.gui_by_label("step")["props"]["visible"], 5)
    c.wait_for(lambda c: c.gui_by_label("shipped result")["value"] == "(choose)", 5)
    assert app.publisher.last_published.replay is None


def test_an_unknown_shipped_name_is_refused(app, client):
    client.set_gui("shipped result", "../../etc/passwd")
    client.wait_for(lambda c: any(n["title"] == "unknown result" for n in c.notifications()), 5)
    client.wait_for(lambda c: c.gui_by_label("shipped result")["value"] == "(choose)", 5)
    assert app.feed.replay is None


def _short_result(name: str = "crossing", steps: int = 5) -> bytes:
    scene = load_scene(shipped_scenes()[name])
    return json.dumps(run_scene(replace(scene, duration=steps * scene.dt, updates_per_step=2))).encode()


def test_an_uploaded_result_replays(app, client):
    upload(client, "my run.json", _short_result())
    client.wait_for(lambda c: 'data-step="0"' in badge(c) and "my run.json" in str(c.gui), 20)
    assert app.feed.replay is not None and app.feed.replay.n_steps == 5
    client.set_gui("step", 4)
    wait_until(lambda: app.feed.latest.replay.index == 4, 5)


@pytest.mark.parametrize(
    ("name", "data", "expected"),
    [
        ("noise.json", b"\x00\xff" * 100, "not UTF-8"),
        ("broken.json", b'{"robot": "mobile_ur5", "steps": [', "not valid JSON"),
        ("crossing.json", (ROOT / "static" / "scenes" / "crossing.json").read_bytes(), "lacks"),  # a scene
        ("picture.png", (ROOT / "docs" / "app.png").read_bytes()[:5000], "not UTF-8"),
        ("empty.json", b"", "not valid JSON"),
    ],
    ids=["noise", "truncated", "a scene file", "a png", "empty"],
)
def test_a_malformed_or_foreign_upload_is_refused_cleanly(app, client, name, data, expected):
    upload(client, name, data)
    client.wait_for(lambda c: any(n["title"] == "cannot open the result" for n in c.notifications()), 10)
    note = next(n for n in client.notifications() if n["title"] == "cannot open the result")
    assert expected in note["body"] and "\n" not in note["body"] and "Traceback" not in note["body"]
    assert app.feed.replay is None and not app.loop.paused
    seq = app.loop.latest.seq
    wait_until(lambda: app.loop.latest.seq > seq + 10)  # the live strip goes on


def test_an_upload_naming_a_file_of_the_server_is_refused(app, client):
    doc = json.loads(_short_result("workshop", 2))
    doc["scene"]["obstacles"][0]["file"] = "/etc/passwd"
    upload(client, "sneaky.json", json.dumps(doc).encode())
    client.wait_for(lambda c: any("only the shipped environments" in n["body"] for n in c.notifications()), 15)
    assert app.feed.replay is None


def test_a_huge_upload_is_refused_before_it_is_buffered(app, client):
    gui = app.server.gui
    transfer = upload(client, "huge.json", b"[" * 4096, declared=MAX_UPLOAD_BYTES + 1)
    client.wait_for(lambda c: any("more than a result upload may have" in n["body"] for n in c.notifications()), 5)
    wait_until(lambda: transfer not in gui._current_file_upload_states, 5)
    # A client that declares a small file and sends a large one is cut off once past the cap.
    lying = upload(client, "lying.json", b" " * (MAX_UPLOAD_BYTES + (8 << 20)), declared=1000, part=4 << 20)
    client.wait_for(lambda c: sum("more than a result upload" in n["body"] for n in c.notifications()) >= 2, 20)
    wait_until(lambda: lying not in gui._current_file_upload_states, 5)
    assert app.feed.replay is None and app.loop.running


def test_estrip_app_replay_bad_files_exit_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"robot": "mobile_ur5", "nq": 9}')
    old = tmp_path / "old.json"
    doc = json.loads(MOVING.read_text())
    del doc["scene"]
    old.write_text(json.dumps(doc))
    for args, expected in (
        (["--replay", str(bad)], "lacks 'joint_names'"),
        (["--replay", str(tmp_path / "none.json")], "cannot read result"),
        (["--replay", str(old)], "--scene"),
        (["--replay", str(old), "--scene", str(shipped_scenes()["crossing"])], "obstacles"),
    ):
        done = subprocess.run(
            [sys.executable, "-m", "estrip_app.main", "--port", "0", *args], capture_output=True, text=True, timeout=60
        )
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1 and expected in lines[0], done.stderr
        assert lines[0].startswith("estrip-app: ") and "Traceback" not in done.stderr


def test_estrip_app_replays_an_older_result_with_its_scene_beside_it(tmp_path):
    old = tmp_path / "old.json"
    doc = json.loads(MOVING.read_text())
    del doc["scene"]
    old.write_text(json.dumps(doc))
    proc, url = start_cli("--replay", str(old), "--scene", str(shipped_scenes()["execute_moving"]))
    try:
        with ViserClient(url) as c:
            c.wait_for(lambda c: 'data-step="0"' in badge(c) and c.node("/robot/0"), 20)
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0
