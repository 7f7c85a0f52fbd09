"""Probe a running estrip-app the way a browser would (tests/docker/run.sh runs it; not a test module).

    python -m tests.docker.probe URL [--timeout S] [--presets NAME,NAME,...]

From the repository root (it imports ``tests.app.viser_ws``). Checks, in order: HTTP 200 on
``/``; then a headless websocket client (``ViserClient``) receives the scene: the strip's line
segments, the robot's meshes, the status badge reporting a certified strip (``valid``), the
metrics reporting a running loop, and the preset dropdown listing exactly ``--presets`` (the
scenes shipped in ``static/scenes``: proves a non-editable install finds them). Prints one line
per check with its time; exit code 0 when all hold, 1 with the reason otherwise.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
import urllib.error
import urllib.request

import numpy as np

from tests.app.viser_ws import ViserClient

_LOOP_HZ = re.compile(r"\*\*loop\*\* ([\d,]+) Hz")


def wait_http_200(url: str, timeout: float) -> float:
    """Seconds until ``GET url`` answered 200; raises TimeoutError with the last failure."""
    t0 = time.monotonic()
    last = "no answer"
    while time.monotonic() - t0 < timeout:
        try:
            with urllib.request.urlopen(url, timeout=5) as r:
                if r.status == 200 and r.read(64):
                    return time.monotonic() - t0
                last = f"HTTP {r.status}"
        except (urllib.error.URLError, OSError) as exc:
            last = str(exc)
        time.sleep(0.25)
    raise TimeoutError(f"no HTTP 200 from {url} within {timeout:.0f} s (last: {last})")


def loop_hz(c: ViserClient) -> float:
    """The loop rate the status panel shows now (0 when it shows none)."""
    with c._lock:  # viser sends a markdown's source as the ``_markdown`` prop
        texts = [g["props"].get("_markdown", "") for g in c.gui.values() if g["type"] == "GuiMarkdownMessage"]
    for text in texts:
        m = _LOOP_HZ.search(text)
        if m:
            return float(m.group(1).replace(",", ""))
    return 0.0


def scene_received(c: ViserClient) -> tuple[list[str], int] | None:
    """The robot's mesh nodes and the number of strip segments, once both are there (the strip
    node starts as one placeholder segment until the loop's first state is drawn)."""
    robot = [n for n in c.nodes if n.startswith("/robot/")]
    lines = c.node("/strip/lines")
    segments = 0 if lines is None else np.asarray(lines["props"]["points"]).size // 6
    return (robot, segments) if robot and segments > 1 else None


def probe(url: str, timeout: float, presets: list[str] | None) -> None:
    t_start = time.monotonic()
    t = wait_http_200(url.rstrip("/") + "/", timeout)
    print(f"probe: HTTP 200 on / after {t:.1f} s")
    t0 = time.monotonic()
    with ViserClient(url, timeout=timeout) as c:
        robot, segments = c.wait_for(lambda c: scene_received(c), timeout)
        print(
            f"probe: scene received after {time.monotonic() - t0:.1f} s: /strip/lines "
            f"({segments} segments), {len(robot)} robot meshes"
        )
        c.wait_for(lambda c: 'data-status="valid"' in c.html(), timeout)
        hz = c.wait_for(loop_hz, timeout)
        print(f"probe: status VALID {time.monotonic() - t_start:.1f} s after the probe started, loop {hz:.0f} Hz")
        dropdown = c.wait_for(lambda c: c.gui_by_label_or_none("preset"), timeout)
        options = list(dropdown["props"]["options"])
        if presets is not None and sorted(options) != sorted(presets):
            raise AssertionError(f"preset dropdown lists {options}, expected the shipped scenes {sorted(presets)}")
        print(f"probe: preset dropdown lists {len(options)} scenes ({', '.join(options)})")
        if c.error is not None:
            raise AssertionError(f"websocket reader failed: {c.error!r}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.docker.probe", description=__doc__.split("\n\n")[0])
    p.add_argument("url", help="the app, e.g. http://127.0.0.1:8080")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds allowed for each check")
    p.add_argument("--presets", default=None, help="comma-separated scene names the preset dropdown must list")
    a = p.parse_args(argv)
    presets = None if a.presets is None else [n for n in a.presets.split(",") if n]
    try:
        probe(a.url, a.timeout, presets)
    except (TimeoutError, AssertionError, OSError) as exc:
        print(f"probe: FAIL: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
