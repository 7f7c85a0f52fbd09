"""Soak the app: animated obstacles, many websocket clients dragging and tuning, for minutes.

    python -m tests.soak.soak [--minutes 2] [--clients 8] [--seed 0] [--json]

The app runs as its own process (``tests.soak.serve``: the real EstripApp plus a recorder of
what it published), on loopback. The harness first measures the unloaded loop rate (no client
connected; the same user model as the clients' drives the Inbox in-process, so the world changes
alike: ``tests.soak.users``), then runs ``--clients`` client threads for a
``--warmup`` (30 s) and then ``--minutes``. Each client connects with viser's wire protocol,
waits for the scene, then for a random 4–15 s drags random obstacles anywhere around the path,
moves random gain sliders (half to twice their defaults), now and then resets, and leaves,
either with a close handshake or by dropping its socket; then it comes back.

Pass criteria (``SoakReport.failures`` lists each one missed):

- zero unhandled exceptions in the server's log (tracebacks, ERROR records);
- the clients do not starve the loop: in every window as long as the unloaded measurement
  (30 s), the loop thread's share of wall time on a CPU stays above half its unloaded share
  (:func:`cpu_share`), and the loop never goes ``MAX_STALL_S`` without an update. The update
  rate is reported beside it but is no criterion: it follows the world the clients make (the
  random gains alone change an update's cost by 2-3x: 30-s windows of a 30-minute soak ranged
  from 257 to 753 updates/s with no trend), so a rate bound fails on the dice, not on the server;
- the server's RSS grows less than ``max_growth_mb`` after the warm-up (in which the working
  set grows to its size: insertions up to max_configs, caches, the first replans; reported
  separately): 10 MB by default (a day-long deploy: ``--minutes 30`` must pass it), the CI
  test's own bound for its 2 minutes (tests/soak/test_soak.py), which also bounds the growth of
  the live heap (``max_heap_growth_mb``, :func:`heap_floor`);
- every recorded state that was published as valid is collision-free under the independent
  judge (``tests/core/judge.py``: coal on the robot's real collision geometry, self-collision
  included, 8 samples between consecutive configurations);
- every client session received the scene; the server stops on SIGTERM within 5 s, exit 0.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import random
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from estrip_core import load_robot
from estrip_core.obstacles import Obstacle

from ..app.viser_ws import ViserClient
from ..core.judge import Judge
from .users import GAIN_RANGES, PAUSE, next_action, slider_label

ROOT = Path(__file__).resolve().parents[2]

#: The server's RSS may grow at most this much after the warm-up [MB] (``max_growth_mb``).
MAX_GROWTH_MB = 10.0
#: The loop may go at most this long without an update [s] (a planning slice is capped at 0.1 s).
MAX_STALL_S = 2.0

#: The widgets a client uses (every client waits for all of them before it acts).
WIDGETS = [*(slider_label(name) for name in GAIN_RANGES), "reset strip"]

#: Log lines that mean an unhandled exception (or an error the app did not expect).
BAD_LOG = ("Traceback", " ERROR ", "Exception in thread", "exception was never retrieved", "CRITICAL")


@dataclass
class ClientStats:
    sessions: int = 0
    actions: int = 0
    frames: int = 0
    failures: list[str] = field(default_factory=list)


@dataclass
class SoakReport:
    """The figures of one soak run (the closing note quotes them)."""

    clients: int
    minutes: float
    unloaded_hz: float
    loaded_hz_min: float
    loaded_hz_mean: float
    unloaded_cpu: float
    loaded_cpu_min: float
    loaded_cpu_mean: float
    max_stall_s: float
    rss_load_start_mb: float
    rss_start_mb: float
    rss_max_mb: float
    rss_end_mb: float
    malloc_end: dict[str, Any] | None
    threads_end: int | None
    heap_start_mb: float
    heap_end_mb: float
    sessions: int
    actions: int
    frames_received: int
    bad_log_lines: list[str]
    states_recorded: int
    valid_states_checked: int
    colliding_states: list[str]
    stop_s: float
    exit_code: int | None
    failures: list[str]

    @property
    def rss_growth_mb(self) -> float:
        """Largest RSS after the warm-up minus the RSS when the warm-up ended [MB]."""
        return self.rss_max_mb - self.rss_start_mb

    @property
    def heap_growth_mb(self) -> float:
        """Growth of the live heap after the warm-up [MB]: see :func:`heap_floor`."""
        return self.heap_end_mb - self.heap_start_mb

    @property
    def ok(self) -> bool:
        return not self.failures

    def _malloc(self) -> str:
        m = self.malloc_end
        if not m:
            return "unknown"
        return f"{m['in_use_mb']:.1f} MB in use, {m['free_mb']:.1f} MB free but kept, {m['heaps']} arenas"

    def text(self) -> str:
        lines = [
            f"soak: {self.clients} clients, {self.minutes:g} min, {self.sessions} sessions, {self.actions} actions, "
            f"{self.frames_received} server frames received",
            f"loop rate: unloaded {self.unloaded_hz:.0f}/s, loaded min {self.loaded_hz_min:.0f}/s "
            f"(30 s windows), mean {self.loaded_hz_mean:.0f}/s",
            f"loop thread on a CPU: unloaded {self.unloaded_cpu:.0%} of wall time, loaded min "
            f"{self.loaded_cpu_min:.0%} (30 s windows), mean {self.loaded_cpu_mean:.0%}; longest stretch "
            f"without an update {self.max_stall_s:.1f} s",
            f"RSS: {self.rss_load_start_mb:.1f} MB at load start, {self.rss_start_mb:.1f} after the warm-up, "
            f"max {self.rss_max_mb:.1f}, end {self.rss_end_mb:.1f} (growth after the warm-up "
            f"{self.rss_max_mb - self.rss_start_mb:+.1f} MB)",
            f"live heap (malloc in use, lowest of 30 s): {self.heap_start_mb:.1f} MB after the warm-up, "
            f"{self.heap_end_mb:.1f} at the end ({self.heap_growth_mb:+.1f} MB)",
            f"malloc at the end: {self._malloc()}; {self.threads_end} threads",
            f"log: {len(self.bad_log_lines)} unhandled-exception lines",
            f"states: {self.states_recorded} recorded, {self.valid_states_checked} valid ones checked, "
            f"{len(self.colliding_states)} colliding",
            f"stop: {self.stop_s:.2f} s, exit code {self.exit_code}",
        ]
        lines += [f"FAIL: {f}" for f in self.failures] or ["PASS"]
        return "\n".join(lines)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def read_records(path: Path) -> list[dict[str, Any]]:
    """The recorder's JSON lines (a last line cut by the reader racing the writer is skipped)."""
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def heap_floor(stats: list[dict[str, Any]], t0: float, t1: float) -> float:
    """The lowest memory malloc had handed out between monotonic times t0 and t1 [MB].

    RSS is a high-water mark: it catches memory malloc keeps (arenas, fragmentation) but moves
    only in steps. The live heap swings by ~10 MB with the clients' traffic; its lowest value
    over 30 s is what every moment of it holds, and rises with anything kept for good."""
    values = [s["malloc"]["in_use_mb"] for s in stats if t0 <= s["wall"] <= t1 and s.get("malloc")]
    return min(values) if values else float("nan")


def rate(stats: list[dict[str, Any]], t0: float, t1: float) -> float:
    """Loop updates per second between monotonic times t0 and t1, from the stats records."""
    window = [s for s in stats if t0 <= s["wall"] <= t1]
    if len(window) < 2:
        return float("nan")
    return (window[-1]["seq"] - window[0]["seq"]) / (window[-1]["wall"] - window[0]["wall"])


def cpu_share(stats: list[dict[str, Any]], t0: float, t1: float) -> float:
    """The loop thread's CPU seconds per wall second between monotonic times t0 and t1.

    Pairs of consecutive stats records count only if both saw the same loop thread (a rebuilt
    loop's clock starts again). NaN if no pair is in the window."""
    window = [s for s in stats if t0 <= s["wall"] <= t1 and s.get("loop_cpu")]
    cpu = wall = 0.0
    for a, b in itertools.pairwise(window):
        if a["loop_cpu"][0] == b["loop_cpu"][0]:
            cpu += b["loop_cpu"][1] - a["loop_cpu"][1]
            wall += b["wall"] - a["wall"]
    return cpu / wall if wall > 0 else float("nan")


def longest_stall(stats: list[dict[str, Any]], t0: float, t1: float) -> float:
    """The longest wall time [s] between t0 and t1 in which the loop published no update, as
    the stats records (one a second) see it: between the first and the last that saw the same
    update (a lower bound; 0 while every record sees a new one)."""
    window = [s for s in stats if t0 <= s["wall"] <= t1]
    longest, since = 0.0, window[0]["wall"] if window else t0
    for a, b in itertools.pairwise(window):
        if b["seq"] != a["seq"]:
            since = b["wall"]
        longest = max(longest, b["wall"] - since)
    return longest


def client_worker(url: str, seed: int, deadline: float, stats: ClientStats, edits: bool = False) -> None:
    """One user, again and again until ``deadline``: connect, interact for a while, leave."""
    rng = random.Random(seed)
    while time.monotonic() < deadline - 2.0:
        stats.sessions += 1
        try:
            c = ViserClient(url)
        except Exception as exc:  # noqa: BLE001 - the report lists it
            stats.failures.append(f"connect failed: {exc!r}")
            time.sleep(1.0)
            continue
        try:
            try:
                c.wait_for(lambda c: c.node("/strip/lines") and all(c.gui_by_label_or_none(w) for w in WIDGETS), 20)
            except TimeoutError:
                stats.failures.append("a client session never received the scene within 20 s")
                continue
            # It has the scene and the widgets: from here frames are counted, not decoded (the
            # server's work is the same; a browser would decode on its own machine, not on the
            # 2 cores the server shares with this harness). With edits the obstacle list changes.
            c.decode = edits
            session_end = min(deadline, time.monotonic() + rng.uniform(4.0, 15.0))
            while time.monotonic() < session_end and not c.closed:
                act(c, rng, edits)
                stats.actions += 1
                time.sleep(rng.uniform(*PAUSE))
            if c.error is not None:
                stats.failures.append(f"client decode error: {c.error!r}")
            stats.frames += c.frames
        finally:
            if rng.random() < 0.3:  # gone without a close handshake
                try:
                    c.ws.socket.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                c.ws.socket.close()
                c._reader.join(2.0)
            else:
                c.close()
        time.sleep(rng.uniform(0.0, 1.0))


def gizmos(c: ViserClient) -> list[str]:
    with c._lock:
        return [n for n, v in c.nodes.items() if v["type"] == "TransformControlsMessage"]


def act(c: ViserClient, rng: random.Random, edits: bool = False) -> None:
    """One user action (tests/soak/users.py) sent as a browser would."""
    names = gizmos(c)
    a = next_action(rng, names, edits)
    if a.kind == "drag":
        c.drag(a.name, a.position)
    elif a.kind == "gain":
        c.set_gui(slider_label(a.name), a.value)
    elif a.kind == "add":
        c.set_gui("add sphere", True)
    elif a.kind == "remove":
        c.set_gui("selected", a.name.removeprefix("/obstacles/"))
        c.set_gui("remove selected", True)
    else:
        c.set_gui("reset strip", True)


def check_states(states: list[dict[str, Any]], samples: int = 8) -> tuple[int, list[str]]:
    """Judge every valid recorded state: (number checked, descriptions of colliding ones)."""
    robots: dict[str, Any] = {}
    checked, colliding = 0, []
    for s in states:
        if not s["valid"]:
            continue
        robot = robots.get(s["robot"]) or robots.setdefault(s["robot"], load_robot(s["robot"]))
        obstacles = [
            Obstacle(
                name=o["name"],
                shape=o["shape"],
                position=np.array(o["position"]),
                wxyz=np.array(o["wxyz"]),
                radius=o["radius"],
                size=np.array(o["size"]),
                length=o["length"],
            )
            for o in s["obstacles"]
        ]
        judge = Judge(robot, obstacles)
        Q = np.array(s["configurations"])
        checked += 1
        if judge.strip_collides(Q, samples) or judge.collides(np.array(s["robot_q"])):
            colliding.append(f"seq {s['seq']} ({s['status']}, {len(Q)} configurations, {len(obstacles)} obstacles)")
    return checked, colliding


def run_soak(
    minutes: float = 2.0,
    clients: int = 8,
    seed: int = 0,
    unloaded_s: float = 30.0,
    warmup_s: float = 30.0,
    scene: str | None = None,
    edits: bool = False,
    keep: bool = False,
    trace_memory: bool = False,
    max_growth_mb: float = MAX_GROWTH_MB,
    max_heap_growth_mb: float | None = None,
) -> SoakReport:
    """Run one soak (see the module docstring) and return its figures."""
    work = Path(tempfile.mkdtemp(prefix="estrip-soak-"))
    record, log_path = work / "record.jsonl", work / "server.log"
    port = free_port()
    settle_s = 2.0
    cmd = [sys.executable, "-m", "tests.soak.serve", "--port", str(port), "--record", str(record)]
    cmd += ["--drive-for", str(settle_s + unloaded_s + 0.5), "--drive-users", str(clients)]
    if scene is not None:
        cmd += ["--scene", scene]
    if trace_memory:  # tracemalloc's growth report from the end of the warm-up, once a minute
        keep = True
        baseline = settle_s + unloaded_s + warmup_s + 5.0
        cmd += ["--trace-memory", str(work / "growth.jsonl"), "--trace-baseline", str(baseline)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with log_path.open("w") as log_file:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log_file, stderr=subprocess.STDOUT, env=env)
    failures: list[str] = []
    url = f"http://127.0.0.1:{port}"
    all_stats: list[ClientStats] = []
    stop_s, exit_code = float("nan"), None
    try:
        t_ready = time.monotonic() + 60
        while not (record.exists() and any(r["kind"] == "stats" for r in read_records(record))):
            if proc.poll() is not None or time.monotonic() > t_ready:
                raise RuntimeError(f"the soak server did not start:\n{log_path.read_text()[-3000:]}")
            time.sleep(0.2)
        time.sleep(settle_s)  # the in-process users have started; the first updates settle
        t_unloaded = time.monotonic()
        time.sleep(unloaded_s)
        t_load = time.monotonic()
        t_warm = t_load + warmup_s  # the load's first warmup_s: the working set grows to its size
        deadline = t_warm + 60.0 * minutes
        threads = []
        for k in range(clients):
            st = ClientStats()
            all_stats.append(st)
            th = threading.Thread(target=client_worker, args=(url, seed * 1000 + k, deadline, st, edits), daemon=True)
            th.start()
            threads.append(th)
            time.sleep(0.2)
        for th in threads:
            th.join(max(1.0, deadline - time.monotonic() + 30.0))
            if th.is_alive():
                failures.append("a client thread did not finish")
        t_end = time.monotonic()
    finally:
        t_stop = time.monotonic()
        proc.terminate()
        try:
            exit_code = proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            exit_code = proc.wait()
        stop_s = time.monotonic() - t_stop

    records = read_records(record)
    stats = [r for r in records if r["kind"] == "stats"]
    states = [r for r in records if r["kind"] == "state"]
    unloaded = rate(stats, t_unloaded, t_load)
    # Windows as long as the unloaded measurement: both then average over as many world changes.
    starts = np.arange(t_load, t_end - unloaded_s / 2, unloaded_s)
    windows = [rate(stats, t, min(t + unloaded_s, t_end)) for t in starts]
    windows = [w for w in windows if np.isfinite(w)]
    cpu_windows = [cpu_share(stats, t, min(t + unloaded_s, t_end)) for t in starts]
    cpu_windows = [w for w in cpu_windows if np.isfinite(w)]
    loaded = [s for s in stats if t_load <= s["wall"] <= t_end]
    rss = [s["rss_mb"] for s in loaded if s["wall"] >= t_warm] or [float("nan")]
    log_lines = log_path.read_text().splitlines()
    bad_lines = [line for line in log_lines if any(b in line for b in BAD_LOG)]
    checked, colliding = check_states([s for s in states if t_load <= s["wall"] <= t_end])

    report = SoakReport(
        clients=clients,
        minutes=minutes,
        unloaded_hz=unloaded,
        loaded_hz_min=min(windows) if windows else float("nan"),
        loaded_hz_mean=rate(stats, t_load, t_end),
        unloaded_cpu=cpu_share(stats, t_unloaded, t_load),
        loaded_cpu_min=min(cpu_windows) if cpu_windows else float("nan"),
        loaded_cpu_mean=cpu_share(stats, t_load, t_end),
        max_stall_s=longest_stall(stats, t_unloaded, t_end),
        rss_load_start_mb=loaded[0]["rss_mb"] if loaded else float("nan"),
        rss_start_mb=rss[0],
        rss_max_mb=max(rss),
        rss_end_mb=rss[-1],
        malloc_end=loaded[-1].get("malloc") if loaded else None,
        heap_start_mb=heap_floor(stats, t_warm, t_warm + 30.0),
        heap_end_mb=heap_floor(stats, t_end - 30.0, t_end),
        threads_end=loaded[-1].get("threads") if loaded else None,
        sessions=sum(s.sessions for s in all_stats),
        actions=sum(s.actions for s in all_stats),
        frames_received=sum(s.frames for s in all_stats),
        bad_log_lines=bad_lines[:20],
        states_recorded=len(states),
        valid_states_checked=checked,
        colliding_states=colliding,
        stop_s=stop_s,
        exit_code=exit_code,
        failures=failures,
    )
    for st in all_stats:
        failures.extend(st.failures)
    if bad_lines:
        failures.append(f"{len(bad_lines)} unhandled-exception lines in the log, first: {bad_lines[0]}")
    if not (report.loaded_cpu_min > 0.5 * report.unloaded_cpu):
        failures.append(
            f"the loop thread's CPU share fell to {report.loaded_cpu_min:.0%} of wall time, below half of "
            f"{report.unloaded_cpu:.0%} unloaded: the clients starve the loop"
        )
    if not (report.max_stall_s < MAX_STALL_S):
        failures.append(f"the loop went {report.max_stall_s:.1f} s without an update (limit {MAX_STALL_S:g} s)")
    if not (report.rss_growth_mb < max_growth_mb):
        failures.append(f"RSS grew {report.rss_growth_mb:.1f} MB after the warm-up (limit {max_growth_mb:g})")
    if max_heap_growth_mb is not None and not (report.heap_growth_mb < max_heap_growth_mb):
        failures.append(
            f"the live heap grew {report.heap_growth_mb:.1f} MB after the warm-up (limit {max_heap_growth_mb:g})"
        )
    if checked < max(10, int(minutes * 60)):
        failures.append(f"only {checked} valid states were recorded and checked")
    if colliding:
        failures.append(f"{len(colliding)} states published as valid collide, first: {colliding[0]}")
    if exit_code != 0 or not stop_s < 5.0:
        failures.append(f"SIGTERM: exit code {exit_code} after {stop_s:.2f} s (want 0 within 5 s)")
    if report.sessions < clients:
        failures.append("fewer client sessions than clients")
    if not failures and not keep:
        for p in (record, log_path):
            p.unlink()
        work.rmdir()
    if failures or keep:
        print(f"soak: server log and record kept in {work}", file=sys.stderr)
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.soak.soak", description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=2.0, help="loaded phase after the warm-up (default 2)")
    p.add_argument("--warmup", type=float, default=30.0, help="load before RSS is measured [s] (default 30)")
    p.add_argument("--clients", type=int, default=8, help="concurrent websocket clients (default 8)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scene", default=None, help="scene file (default: the app's default scene)")
    p.add_argument(
        "--edits",
        action="store_true",
        help="clients also add and remove obstacles (up to 6: a bigger problem, so the loop rate "
        "falls below the reference, which is measured without additions)",
    )
    p.add_argument("--keep", action="store_true", help="keep the server log and record")
    p.add_argument(
        "--max-growth",
        type=float,
        default=MAX_GROWTH_MB,
        help=f"RSS growth allowed after the warm-up [MB] (default {MAX_GROWTH_MB:g})",
    )
    p.add_argument(
        "--trace-memory",
        action="store_true",
        help="run the server under tracemalloc (slower) and keep its growth report (growth.jsonl)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    a = p.parse_args(argv)
    report = run_soak(
        a.minutes,
        a.clients,
        a.seed,
        warmup_s=a.warmup,
        scene=a.scene,
        edits=a.edits,
        keep=a.keep,
        trace_memory=a.trace_memory,
        max_growth_mb=a.max_growth,
    )
    if a.json:
        print(json.dumps({**report.__dict__, "rss_growth_mb": report.rss_growth_mb, "ok": report.ok}, indent=2))
    else:
        print(report.text())
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
