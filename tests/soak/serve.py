"""The app under soak, in its own process: the real :class:`~estrip_app.server.EstripApp`, plus a recorder.

    python -m tests.soak.serve --port P --record FILE [--scene FILE] [--sample-hz 4]

With ``--drive-for S`` it first plays the soak's user model for S seconds straight into the
Inbox (``drive``): the harness's unloaded reference, the same world changes without clients.

The recorder thread writes JSON lines to ``FILE``: once a second a ``stats`` record (update
counter, published frames, RSS, error counters) and, ``--sample-hz`` times a second, a
``state`` record of the newest *published* snapshot, i.e. what the clients were shown: its
status, every strip configuration, the robot's configuration and the obstacles exactly as the
update placed them. The soak harness checks those states independently afterwards. The stats
also carry glibc's heap figures and the thread count (tests/soak/memtrace.py).

With ``--trace-memory FILE`` tracemalloc runs from the start (slower: a diagnosis, not a soak
figure): ``stats`` records then carry the Python heap's size (``traced_mb``), and FILE gets, every
``--trace-every`` seconds, the allocation sites that grew most since ``--trace-baseline`` seconds.
With ``ESTRIP_SOAK_COUNT_OBJECTS=1``, every tenth ``stats`` record counts the live objects of
the types in ``COUNTED`` (a full walk of the heap: slower). With ``NUMBA_NRT_STATS=1`` they
carry the number of arrays numba's kernels allocated that are still alive (``nrt_live``:
tracemalloc does not see those).

Logging goes to stderr as ``estrip-app`` configures it; SIGTERM stops it cleanly (exit 0).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import random
import signal
import sys
import threading
import time
import tracemalloc
from pathlib import Path
from typing import Any, TextIO

from numba.core.runtime import rtsys

from estrip_app.logs import configure_logging
from estrip_app.server import AppConfig, EstripApp

from . import memtrace
from .users import PAUSE, next_action


def rss_mb() -> float:
    """This process's resident set size [MB] (Linux)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


#: Types whose live instances ESTRIP_SOAK_COUNT_OBJECTS counts: holders of native memory
#: (websocket connections and their zstd contexts, strips, planners) and asyncio's.
COUNTED = ("ServerConnection", "ElasticStrip", "RRTConnect", "StripState", "Task", "Future", "coroutine", "frame")


def state_record(snap: Any) -> dict[str, Any] | None:
    """A published snapshot as a JSON record (None before its first update)."""
    state = snap.state
    if state is None:
        return None
    return {
        "kind": "state",
        "wall": time.monotonic(),
        "seq": snap.seq,
        "robot": snap.robot.name,
        "status": state.status,
        "valid": bool(state.valid),
        "planner": state.planner,
        "replans": state.replans,
        "configurations": state.configurations.tolist(),
        "robot_q": state.robot_q.tolist(),
        "obstacles": [
            {
                "name": o.name,
                "shape": o.shape,
                "position": o.position.tolist(),
                "wxyz": o.wxyz.tolist(),
                "radius": o.radius,
                "size": o.size.tolist(),
                "length": o.length,
            }
            for o in snap.obstacles
        ],
    }


def compiled_signatures() -> int:
    """How many typed versions of estrip_core's kernels this process holds (compiled or loaded
    from numba's cache): each is machine code kept for good, a step of native heap."""
    from tests.docker.kernels import kernels

    return sum(len(d.signatures) for d in kernels().values())


def loop_cpu() -> tuple[int, float] | None:
    """(thread id, CPU seconds) of the strip loop's thread, or None while none runs.

    Its CPU time grows only while it holds the GIL or runs a kernel without it: waiting for the
    GIL costs it none. Its share of wall time is what clients can take from it, whatever the
    world (the update rate also follows the gains and obstacles the clients set)."""
    for th in threading.enumerate():
        if th.name == "StripLoop" and th.ident is not None and th.is_alive():
            try:
                return th.ident, time.clock_gettime(time.pthread_getcpuclockid(th.ident))
            except OSError:  # it ended between the two calls
                return None
    return None


def record(app: EstripApp, out: TextIO, sample_hz: float, stop: threading.Event) -> None:
    """Write stats once a second and published states ``sample_hz`` times a second until ``stop``."""
    period = 1.0 / sample_hz
    next_stats = 0.0
    last_seq = -1
    stats_count = 0
    while not stop.wait(period):
        now = time.monotonic()
        published = app.publisher.last_published if app.publisher is not None else None
        if published is not None and published.seq != last_seq:
            rec = state_record(published)
            if rec is not None:
                out.write(json.dumps(rec) + "\n")
                last_seq = published.seq
        if now >= next_stats:
            next_stats = now + 1.0
            stats_count += 1
            loop = app.loop
            stats = {
                "kind": "stats",
                "wall": now,
                "seq": loop.latest.seq,
                "loop_hz": loop.latest.loop_hz,
                "loop_running": loop.running,
                "loop_cpu": loop_cpu(),
                "step_errors": loop.step_errors,
                "frames": app.publisher.frames,
                "publish_errors": app.publisher.errors,
                "rss_mb": rss_mb(),
                "memory_keeper": None
                if app.memory is None
                else {"runs": app.memory.runs, "collect_s": app.memory.collect_s},
                "threads": memtrace.os_threads(),
                "malloc": memtrace.malloc_stats(),
                "kernels": compiled_signatures(),
            }
            if tracemalloc.is_tracing():
                stats["traced_mb"] = tracemalloc.get_traced_memory()[0] / 2**20
            if os.environ.get("ESTRIP_SOAK_COUNT_OBJECTS") == "1" and stats_count % 10 == 0:
                stats["objects"] = memtrace.live_objects(COUNTED)
            if os.environ.get("NUMBA_NRT_STATS") == "1":  # arrays numba's kernels allocated, still alive
                nrt = rtsys.get_allocation_stats()
                stats["nrt_live"] = nrt.alloc - nrt.free
            out.write(json.dumps(stats) + "\n")
        out.flush()


def trace_growth(out: Path, baseline_s: float, every_s: float, stop: threading.Event) -> None:
    """Every ``every_s`` seconds after ``baseline_s``, write the sites that grew since then (JSON lines)."""
    t0 = time.monotonic()
    if stop.wait(baseline_s):
        return
    base = tracemalloc.take_snapshot()
    with out.open("w") as f:
        while not stop.wait(every_s):
            now = tracemalloc.take_snapshot()
            rec = {
                "t": time.monotonic() - t0,
                "rss_mb": rss_mb(),
                "traced_mb": tracemalloc.get_traced_memory()[0] / 2**20,
            }
            rec["malloc"] = memtrace.malloc_stats()
            rec["top"] = memtrace.top_growth(base, now)
            f.write(json.dumps(rec) + "\n")
            f.flush()
            del now


def drive(app: EstripApp, seconds: float, users: int, seed: int, stop: threading.Event) -> None:
    """Play ``users`` soak users for ``seconds`` straight into the Inbox (no client connected):
    the unloaded reference sees the same kind of world changes as the loaded phase."""
    rng = random.Random(seed)
    deadline = time.monotonic() + seconds
    inbox = app.inbox
    assert inbox is not None
    while time.monotonic() < deadline and not stop.is_set():
        a = next_action(rng, [o.name for o in inbox.snapshot().obstacles])
        if a.kind == "drag":
            inbox.move_obstacle(a.name, a.position, (1.0, 0.0, 0.0, 0.0))
        elif a.kind == "gain":
            inbox.set_param(a.name, a.value)
        elif a.kind == "reset":
            inbox.request_reset()
        stop.wait(rng.uniform(*PAUSE) / users)


def load_offered_robots() -> None:
    """Load every robot the app offers into ``load_robot``'s cache (the named ones and the
    shipped scenes'), and build each preset's strip once (its mesh and point hierarchies are
    kept per file, like the robots)."""
    from estrip_core import load_robot, load_scene, robot_names, shipped_scenes

    log = logging.getLogger("estrip.soak")
    for robot in robot_names():
        try:
            load_robot(robot)
        except Exception:  # noqa: BLE001 - the soak goes on; the app reports a robot that fails
            log.exception("warm-up: robot %s did not load", robot)
    for name, path in shipped_scenes().items():
        try:
            load_scene(path).make_strip()
        except Exception:  # noqa: BLE001
            log.exception("warm-up: preset %s did not build", name)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.soak.serve")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--record", type=Path, required=True)
    p.add_argument("--scene", default=None)
    p.add_argument("--sample-hz", type=float, default=4.0)
    p.add_argument("--no-animate", action="store_true", help="start with scripted motion paused")
    p.add_argument("--drive-for", type=float, default=0.0, help="play soak users in-process for this long [s]")
    p.add_argument("--drive-users", type=int, default=8, help="how many users --drive-for plays")
    p.add_argument("--trace-memory", type=Path, default=None, help="run tracemalloc; write growing sites here")
    p.add_argument("--trace-baseline", type=float, default=90.0, help="seconds before the baseline snapshot")
    p.add_argument("--trace-every", type=float, default=60.0, help="seconds between growth reports")
    p.add_argument("--trace-frames", type=int, default=8, help="traceback depth tracemalloc keeps")
    a = p.parse_args(argv)
    if a.trace_memory is not None:
        tracemalloc.start(a.trace_frames)
    configure_logging()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    app = EstripApp(AppConfig(port=a.port, scene=a.scene, light_geometry=True, animate=not a.no_animate)).start()
    app.wait_ready(30)
    logging.getLogger("estrip.soak").info("serving on %s, recording to %s", app.url, a.record)
    # The app keeps the robots it has loaded (``load_robot``'s cache, at most 16: models,
    # collision and visual geometry, 10-70 MB each) and the hierarchies of the mesh and point
    # files it has read: a bounded working set, not a leak. Every robot and preset is loaded
    # during the warm-up so that none first loaded later counts as growth. (This was added for
    # 29.9 MB of live-heap growth in one CI run, read then as robots first visited; the soak's
    # users never switch robots or presets (tests/soak/users.py), and that growth was most
    # likely the kinematics pool's, fixed since. The soak's figures are measured with it.)
    threading.Thread(target=load_offered_robots, name="SoakRobotWarmup", daemon=True).start()
    if a.trace_memory is not None:
        args = (a.trace_memory, a.trace_baseline, a.trace_every, stop)
        threading.Thread(target=trace_growth, args=args, name="SoakMemoryTrace", daemon=True).start()
    if a.drive_for > 0:
        args = (app, a.drive_for, a.drive_users, 0, stop)
        threading.Thread(target=drive, args=args, name="SoakDriver", daemon=True).start()
    with a.record.open("w") as out:
        try:
            record(app, out, a.sample_hz, stop)
        finally:
            app.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
