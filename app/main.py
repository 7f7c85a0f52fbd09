"""``estrip-app``: serve the live elastic strip in the browser.

    estrip-app [--host 127.0.0.1] [--port 8080] [--robot NAME | --robot PATH.urdf [--srdf FILE]
               [--package-dir DIR] [--tool FRAME] [--mobile]] [--scene FILE] [--light] [--max-rate HZ]
               [--replay RESULT.json]

The port defaults to the environment variable ``ESTRIP_PORT``, else 8080: the Docker image's
HEALTHCHECK probes the same variable, so the two agree. SIGTERM and Ctrl-C stop it cleanly. A
bad scene, robot, robot file or result file is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from estrip_core import EstripError, RobotSpec

from .logs import configure_logging
from .server import AppConfig, EstripApp


def parse_args(argv: list[str] | None) -> AppConfig:
    p = argparse.ArgumentParser(prog="estrip-app", description="Elastic strips, live in the browser (viser).")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default: loopback; viser has no login)")
    p.add_argument("--port", type=int, default=None, help="TCP port (default: $ESTRIP_PORT, else 8080)")
    p.add_argument(
        "--robot",
        default=None,
        help="robot name (see 'estrip robots') or PATH.urdf; default: the scene's",
    )
    p.add_argument("--srdf", default=None, metavar="FILE", help="the URDF robot's SRDF (its self-collision pairs)")
    p.add_argument(
        "--package-dir",
        action="append",
        default=[],
        metavar="DIR",
        help="where the URDF's package:// meshes are (repeatable)",
    )
    p.add_argument("--tool", default=None, metavar="FRAME", help="the URDF robot's tool frame (default: its last)")
    p.add_argument("--mobile", action="store_true", help="put the URDF robot on the holonomic base")
    p.add_argument("--scene", default=None, help="scene file (default: the shipped crossing scene)")
    p.add_argument("--light", action="store_true", help="show collision meshes instead of visual meshes")
    p.add_argument("--max-rate", type=float, default=None, metavar="HZ", help="cap the strip update rate")
    p.add_argument("--no-animate", action="store_true", help="start with scripted obstacle motion paused")
    p.add_argument(
        "--replay",
        default=None,
        metavar="RESULT",
        help="show a result file of 'estrip run' step by step (--scene: the scene it was run from, for an older file)",
    )
    a = p.parse_args(argv)
    if a.port is None:
        env = os.environ.get("ESTRIP_PORT", "").strip() or "8080"
        if not (env.isascii() and env.isdigit() and int(env) <= 65535):
            p.error(f"ESTRIP_PORT must be a port number in 0..65535, got {env!r}")
        a.port = int(env)
    if not 0 <= a.port <= 65535:
        p.error(f"--port must be in 0..65535, got {a.port}")
    if a.max_rate is not None and not a.max_rate > 0:
        p.error(f"--max-rate must be > 0, got {a.max_rate}")
    robot: str | RobotSpec | None = a.robot
    if a.robot is not None and a.robot.lower().endswith(".urdf"):
        # Relative paths are the working directory's. Raises RobotError (one line) for a bad file.
        mapping = {"urdf": a.robot, "srdf": a.srdf, "package_dirs": a.package_dir, "tool": a.tool, "mobile": a.mobile}
        robot = RobotSpec.from_mapping({k: v for k, v in mapping.items() if v is not None})
    elif a.srdf is not None or a.package_dir or a.tool is not None or a.mobile:
        p.error("--srdf, --package-dir, --tool and --mobile go with --robot PATH.urdf")
    return AppConfig(
        host=a.host,
        port=a.port,
        robot=robot,
        scene=a.scene,
        light_geometry=a.light,
        max_rate_hz=a.max_rate,
        animate=not a.no_animate,
        replay=a.replay,
    )


def main(argv: list[str] | None = None) -> int:
    try:
        config = parse_args(argv)
    except EstripError as exc:  # a robot file that is not there or not valid
        print(f"estrip-app: {exc}", file=sys.stderr)
        return 2
    configure_logging()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        app = EstripApp(config).start()
    except EstripError as exc:
        print(f"estrip-app: {exc}", file=sys.stderr)
        return 2
    print(f"estrip-app: open {app.url} in a browser (Ctrl-C stops)", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        app.stop()
    print("estrip-app: stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
