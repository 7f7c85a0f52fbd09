"""Reaction in clutter: how fast the strip answers a moving obstacle when obstacles sit on the path.

    python bench/reaction.py [--layouts 3] [--frames 200] [--ompl-every 10] [--swept-hulls] [--json OUT]

The problem family (issue 13): a fixed Panda between a start and a goal 2 rad apart in joint
space, eight spheres of 5-15 cm radius of which two sit on the straight joint-space path, and one
more sphere that descends through the workspace by 1 cm per frame. The strip is carried from frame
to frame and stepped until it is certified (at most ``--max-updates`` updates); a frame's
*reaction* is the wall time of those updates. Reported per layout and overall:

- reaction per frame, median / p90 [ms], and the updates per frame; and against issue 13's
  yardstick, one ``estrip bench`` panda 32 x 8 update, timed before and after each layout in
  the same process (``reference_ms``; the closing ``summary`` line gives the medians over the
  layouts of the reactions and of each layout's ratio to its own reference);
- the strip's size (configurations) and insertions per second of strip time;
- recovery: when the first strip (the straight plan, through the spheres) is certified, in updates
  and ms;
- the frame-to-frame jump: the largest joint-space distance [rad] between the strips of two
  consecutive frames at the same path parameter (arc length);
- whether every certified frame is collision-free under an independent coal check of the robot's
  real collision meshes (dense samples between configurations);
- the frames in which the descending sphere hits the robot at its start or its goal (coal, the
  real meshes): no collision-free path exists there, so they count neither in the reaction nor
  among the uncertified frames (reported as ``frames_ends_colliding``; the strip is stepped
  through them all the same, and reported invalid);
- the frames the strip leaves uncertified that provably have no collision-free path at all (the
  arm's first body touches the descending sphere somewhere on the turn every path must make:
  :func:`no_path`): set apart the same way (``frames_no_path``).

``--swept-hulls`` makes the strips certify with the swept hulls of ``estrip_core.swept`` (opt-in,
see the README: far fewer configurations near obstacles).

OMPL's RRT-Connect (a coal checker on the same meshes, from Python, planning from scratch every
``--ompl-every``-th frame) runs beside it on the same frames: its planning time per frame, its
path's frame-to-frame jump and its collisions under the same check. VAMP has no wheel for this
platform (issue 13 quotes its figures).
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from estrip_core import ElasticStrip, Obstacle, ObstacleSet, StripParams, load_robot  # noqa: E402
from estrip_core.bench import Case, case_strip  # noqa: E402
from tests.core.judge import Judge  # noqa: E402

ROBOT = "panda"
SPAN = 2.0  # joint-space distance between start and goal [rad]

#: Issue 13's yardstick: the reaction is compared with one update of this ``estrip bench`` case.
REFERENCE = Case(ROBOT, 32, 8)


class Reference:
    """One update of :data:`REFERENCE`, timed beside each layout rather than in another run: this
    machine's speed swings by up to 2x from one minute to the next, and a ratio of two figures
    measured minutes apart says more about the swing than about the strip."""

    WARMUP = 50
    WORLDS = 1000  # the bench's oscillating worlds, taken in turn (and again from the first)

    def __init__(self, robot) -> None:
        self.strip, _, self.worlds = case_strip(REFERENCE, self.WORLDS, robot=robot)
        self.k = 0
        self.median_ms(self.WARMUP)

    def median_ms(self, updates: int) -> float:
        """The median of ``updates`` timed updates [ms]."""
        ms = np.empty(updates)
        for n in range(updates):
            world = self.worlds[self.k % len(self.worlds)]
            self.k += 1
            t0 = time.perf_counter()
            self.strip.step(world)
            ms[n] = 1e3 * (time.perf_counter() - t0)
        return float(np.median(ms))


@dataclass(frozen=True)
class Layout:
    start: np.ndarray
    goal: np.ndarray
    spheres: tuple[Obstacle, ...]  # the eight static ones
    falling: Obstacle  # its position is the first frame's

    def world(self, frame: int) -> list[Obstacle]:
        drop = np.array([0.0, 0.0, -0.01 * frame])
        return [*self.spheres, self.falling.moved(self.falling.position + drop)]


def _hand_points(robot, q: np.ndarray) -> np.ndarray:
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    return np.array([data.oMi[j].translation for j in range(4, 8)])  # elbow to wrist


def make_layout(robot, rng: np.random.Generator) -> Layout:
    """A random layout of the family (see the module docstring)."""
    while True:
        layout = _try_layout(robot, rng)
        if layout is not None:
            return layout


def _try_layout(robot, rng: np.random.Generator) -> Layout | None:
    arm = np.arange(7)
    lo, hi = robot.lower, robot.upper
    start = robot.q_nominal.copy()
    start[arm] += rng.uniform(-0.4, 0.4, 7)
    direction = rng.normal(size=7)
    direction[0] += 2.5 * np.sign(direction[0])  # mostly about the vertical axis
    direction /= np.linalg.norm(direction)
    goal = start.copy()
    goal[arm] += SPAN * direction
    if not np.all((goal[arm] >= lo[arm] + 0.05) & (goal[arm] <= hi[arm] - 0.05)):
        return None
    spheres: list[Obstacle] = []
    for k, s in enumerate((0.35, 0.65)):  # two on the straight path, on the forearm or the wrist
        pts = _hand_points(robot, start + s * (goal - start))
        r = rng.uniform(0.05, 0.1)
        spheres.append(Obstacle(name=f"on_path_{k}", shape="sphere", radius=r, position=pts[rng.integers(1, 4)]))
    judge = Judge(robot, spheres)
    if judge.collides(start) or judge.collides(goal):
        return None
    for _ in range(1000):
        if len(spheres) == 8:
            break
        r = rng.uniform(0.05, 0.15)
        p = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(0.05, 1.1)])
        if np.linalg.norm(p[:2]) < 0.25 + r:  # not on the robot's base
            continue
        candidate = Obstacle(name=f"s{len(spheres)}", shape="sphere", radius=r, position=p)
        judge = Judge(robot, [*spheres, candidate])
        if not (judge.collides(start) or judge.collides(goal)):
            spheres.append(candidate)
    if len(spheres) < 8:
        return None
    mid = _hand_points(robot, start + 0.5 * (goal - start))[2]
    falling = Obstacle(name="falling", shape="sphere", radius=0.1, position=np.array([mid[0], mid[1], 1.6]))
    return Layout(start, goal, tuple(spheres), falling)


def resample(Q: np.ndarray, m: int = 64) -> np.ndarray:
    """The joint-space polyline Q (n, nq) at m points evenly spaced in arc length."""
    seg = np.linalg.norm(np.diff(Q, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(Q[:1], m, axis=0)
    t = np.linspace(0.0, s[-1], m)
    return np.stack([np.interp(t, s, Q[:, k]) for k in range(Q.shape[1])], axis=1)


def jump(a: np.ndarray, b: np.ndarray) -> float:
    """Largest joint-space distance between two paths at equal arc-length fractions [rad]."""
    return float(np.linalg.norm(resample(a) - resample(b), axis=1).max())


#: Joint step [rad] of :func:`no_path`'s sweep (a body 0.1 m from the axis moves 0.1 mm).
SWEEP_STEP = 1e-3


def no_path(robot, judge: Judge, start: np.ndarray, goal: np.ndarray) -> bool:
    """A proof that no collision-free path joins ``start`` and ``goal`` (False: none found).

    The bodies of a joint on the fixed world (the arm's first) are placed by that joint alone,
    and every path turns it through each value between its start and goal: where one of those
    bodies touches an obstacle (the judge, real meshes) at such a value, every path does. A
    sphere resting on the Panda's shoulder makes such frames (0.2 mm from it at the start, into
    it 0.05 rad further round). Sampled every ``SWEEP_STEP``: a touch between two samples is
    missed, so frames are only ever kept, never set apart wrongly."""
    model = robot.model
    for j in range(1, model.njoints):
        if model.parents[j] != 0 or model.joints[j].nq != 1:
            continue
        k = model.joints[j].idx_q
        steps = max(2, int(np.ceil(abs(goal[k] - start[k]) / SWEEP_STEP)) + 1)
        q = start.copy()
        for value in np.linspace(start[k], goal[k], steps):
            q[k] = value
            if judge.bodies_collide(q, j):
                return True
    return False


def _until_certified(strip: ElasticStrip, world: ObstacleSet, max_updates: int):
    """Step ``strip`` in ``world`` until it is certified or ``max_updates`` were made;
    returns (last state, updates made, midpoints inserted)."""
    k = inserted = 0
    while True:
        state = strip.step(world)
        k += 1
        inserted += state.insertions
        if state.valid or k >= max_updates:
            return state, k, inserted


def run_estrip(
    robot, layout: Layout, frames: int, max_updates: int, check_every: int, swept_hulls: bool = False
) -> dict:
    params = StripParams(min_configs=24)
    path = np.stack([layout.start, layout.goal])
    # Warm-up, as `estrip bench` does: a throwaway strip recovers once in its own copy of the
    # first world, so that the compiled kernels are loaded (tens of milliseconds each on first
    # call) before the timed recovery, which otherwise measured the loading too.
    warm = ElasticStrip(robot, path, 24, params, swept_hulls=swept_hulls)
    _until_certified(warm, ObstacleSet.from_obstacles(layout.world(0)), max_updates)
    strip = ElasticStrip(robot, path, 24, params, swept_hulls=swept_hulls)
    reaction, updates, sizes, jumps, ins = [], [], [], [], 0
    recovery = None
    colliding = checked = uncertified = 0
    previous = None
    strip_time = 0.0
    blocked = 0  # frames whose start or goal collides: no certified strip exists
    no_paths = 0  # frames proved to have no collision-free path (no_path): neither
    for frame in range(frames):
        obstacles = layout.world(frame)
        world = ObstacleSet.from_obstacles(obstacles)
        t0 = time.perf_counter()
        state, k, inserted = _until_certified(strip, world, max_updates)
        dt = time.perf_counter() - t0
        ins += inserted
        strip_time += dt
        judge = Judge(robot, obstacles)
        ends_free = not (judge.collides(layout.start) or judge.collides(layout.goal))
        pathless = ends_free and not state.valid and no_path(robot, judge, layout.start, layout.goal)
        no_paths += pathless
        sizes.append(state.n_configs)
        if frame == 0:
            recovery = {"updates": k, "ms": round(1e3 * dt, 2), "certified": bool(state.valid)}
        elif ends_free and not pathless:
            reaction.append(1e3 * dt)
            updates.append(k)
        if ends_free:
            uncertified += not (state.valid or pathless)
        else:
            blocked += 1  # a strip certified here would collide: the check below counts it
        Q = np.asarray(state.configurations)
        if previous is not None and state.valid:
            jumps.append(jump(previous, Q))
        if state.valid:
            previous = Q
            if check_every and frame % check_every == 0:
                checked += 1
                colliding += judge.strip_collides(Q, samples=8) or not ends_free
    r = np.asarray(reaction)
    return {
        "reaction_ms_median": round(float(np.median(r)), 3) if len(r) else None,
        "reaction_ms_p90": round(float(np.percentile(r, 90)), 3) if len(r) else None,
        "updates_per_frame_mean": round(float(np.mean(updates)), 2) if updates else None,
        "configs_mean": round(float(np.mean(sizes)), 1),
        "configs_max": int(np.max(sizes)),
        "insertions_per_s": round(ins / max(strip_time, 1e-9), 1),
        "recovery": recovery,
        "jump_rad_median": round(float(np.median(jumps)), 4) if jumps else None,
        "jump_rad_max": round(float(np.max(jumps)), 4) if jumps else None,
        "frames_uncertified": uncertified,
        "frames_ends_colliding": blocked,
        "frames_no_path": no_paths,
        "checked": checked,
        "colliding": colliding,
    }


def run_ompl(robot, layout: Layout, frames: int, every: int, timeout: float = 2.0) -> dict | None:
    """OMPL's RRT-Connect from scratch on every ``every``-th frame: a coal validity checker on the
    real collision meshes (self-collision included), edges checked at 1/200 of the space's extent,
    the path simplified. None when OMPL is not installed."""
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError:
        return None
    ou.setLogLevel(ou.LOG_NONE)
    nq = robot.nq
    arm = ~np.isin(np.arange(nq), [7, 8])  # the fingers are held, as the strip holds them
    dims = np.flatnonzero(arm)
    space = ob.RealVectorStateSpace(len(dims))
    bounds = ob.RealVectorBounds(len(dims))
    for k, d in enumerate(dims):
        bounds.setLow(k, float(robot.lower[d]))
        bounds.setHigh(k, float(robot.upper[d]))
    space.setBounds(bounds)
    times, jumps, colliding, failed, blocked, no_paths = [], [], 0, 0, 0, 0
    previous = None
    for frame in range(1, frames, every):
        obstacles = layout.world(frame)
        judge = Judge(robot, obstacles)
        if judge.collides(layout.start) or judge.collides(layout.goal):
            blocked += 1  # no path exists (OMPL would say so at once): not timed, as for the strip
            continue
        ss = og.SimpleSetup(space)

        def full(state) -> np.ndarray:
            q = layout.start.copy()
            q[dims] = [state[k] for k in range(len(dims))]
            return q

        ss.setStateValidityChecker(lambda state, judge=judge: not judge.collides(full(state)))
        start, goal = space.allocState(), space.allocState()
        for k, d in enumerate(dims):
            start[k], goal[k] = float(layout.start[d]), float(layout.goal[d])
        ss.setStartAndGoalStates(start, goal)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(0.005)
        ss.setPlanner(og.RRTConnect(si))
        t0 = time.perf_counter()
        solved = ss.solve(timeout) and ss.haveExactSolutionPath()
        if solved:
            ss.simplifySolution()
        elapsed = 1e3 * (time.perf_counter() - t0)
        if not solved and no_path(robot, judge, layout.start, layout.goal):
            no_paths += 1  # as for the strip: no planner could, so the frame is not timed
            continue
        times.append(elapsed)
        if not solved:
            failed += 1
            continue
        path = ss.getSolutionPath()
        Q = np.array([full(path.getState(i)) for i in range(path.getStateCount())])
        colliding += judge.strip_collides(Q, samples=40)
        if previous is not None:
            jumps.append(jump(previous, Q))
        previous = Q
    t = np.asarray(times)
    return {
        "planning_ms_median": round(float(np.median(t)), 1) if len(t) else None,
        "planning_ms_p90": round(float(np.percentile(t, 90)), 1) if len(t) else None,
        "jump_rad_median": round(float(np.median(jumps)), 3) if jumps else None,
        "frames": len(times),
        "failed": failed,
        "colliding": colliding,
        "frames_ends_colliding": blocked,
        "frames_no_path": no_paths,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--layouts", type=int, default=3)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--max-updates", type=int, default=200)
    ap.add_argument("--check-every", type=int, default=10, help="judge every k-th certified frame")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ompl-every", type=int, default=10, help="OMPL plans every k-th frame (0: not at all)")
    ap.add_argument("--swept-hulls", action="store_true", help="the strip certifies with swept hulls (opt-in)")
    ap.add_argument("--reference-updates", type=int, default=200, help="timed updates of the reference case per layout")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()
    robot = load_robot(ROBOT)
    reference = Reference(robot)  # before the freeze below: it lives as long as the robot
    # As the app does (app/memory.py): what is alive once the robot is loaded is moved out of the
    # collector's sight, so that a full collection walks only what came later (measured here: one
    # 36 ms pause in 300 frames without it, none with it).
    gc.collect()
    gc.freeze()
    rng = np.random.default_rng(args.seed)
    rows = []
    for k in range(args.layouts):
        layout = make_layout(robot, rng)
        before = reference.median_ms(args.reference_updates // 2)
        est = run_estrip(robot, layout, args.frames, args.max_updates, args.check_every, args.swept_hulls)
        ref = 0.5 * (before + reference.median_ms(args.reference_updates - args.reference_updates // 2))
        row = {"layout": k, "estrip": est, "reference_ms": round(ref, 4)}
        if args.ompl_every:
            row["ompl"] = run_ompl(robot, layout, args.frames, args.ompl_every)
        print(json.dumps(row), flush=True)
        rows.append(row)
    print(json.dumps({"summary": summary(rows)}), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


def summary(rows: list[dict]) -> dict:
    """Issue 13's figures over the layouts: the medians of the layouts' reaction medians and p90s
    [ms], and the same of each layout's ratio to the reference update timed beside it."""
    timed = [r for r in rows if r["estrip"]["reaction_ms_median"] is not None]
    if not timed:
        return {"layouts": 0}
    med = np.array([r["estrip"]["reaction_ms_median"] for r in timed])
    p90 = np.array([r["estrip"]["reaction_ms_p90"] for r in timed])
    ref = np.array([r["reference_ms"] for r in timed])
    recovery = [r["estrip"]["recovery"]["ms"] for r in rows]
    return {
        "layouts": len(timed),
        "reaction_ms_median": round(float(np.median(med)), 3),
        "reaction_ms_p90": round(float(np.median(p90)), 3),
        "reference_ms": round(float(np.median(ref)), 4),
        "ratio_median": round(float(np.median(med / ref)), 2),
        "ratio_p90": round(float(np.median(p90 / ref)), 2),
        "recovery_ms_median": round(float(np.median(recovery)), 1),
        "recovery_within_50_ms": int(sum(ms <= 50.0 for ms in recovery)),
        "configs_mean": round(float(np.mean([r["estrip"]["configs_mean"] for r in rows])), 1),
        "frames_uncertified": int(sum(r["estrip"]["frames_uncertified"] for r in rows)),
        "colliding": f"{sum(r['estrip']['colliding'] for r in rows)} of {sum(r['estrip']['checked'] for r in rows)}",
    }


if __name__ == "__main__":
    main()
