"""``estrip bench``: time the full certified strip update against the Pinocchio floor.

Each case builds a strip of ``n_configs`` configurations and ``n_obstacles`` obstacles (mixed
spheres and boxes; in a point-cloud case, one cloud of ``points`` points a synthetic depth
camera sees, :mod:`estrip_core.synthetic`) that move every update, so nothing can be cached
away, warms up, then times
``ElasticStrip.step`` (forces, mapping, deformation, bubbles, connectivity of every pair,
insertion and removal, self-collision). The *floor* of a case is the unavoidable work done by
Pinocchio's own C++ batch calls for the same strip: ``computeJointJacobians`` for every
configuration plus ``computeDistances`` over all spine-capsule x obstacle pairs (a cloud as
coal's octree of voxels of the points' diameter: coal has no faster point-cloud distance, so that
"floor" is above the strip's update and the ratio below 1).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from .meshes import points_geometry
from .obstacles import Obstacle, ObstacleSet, wxyz_to_matrix
from .params import StripParams
from .robot import Robot, default_plan, load_robot
from .strip import ElasticStrip
from .synthetic import shelf_points

#: The paper's rate (9-DOF strip on an SGI Indigo2), for reference [Hz].
PAPER_RATE_HZ = (10.0, 15.0)


@dataclass(frozen=True)
class Case:
    """One benchmark case."""

    robot: str
    n_configs: int
    n_obstacles: int
    mode: str = "free"
    points: int = 0  # > 0: the one obstacle is a point cloud of this many points
    clutter: bool = False  # obstacles on the planned sweep (the strip bends and grows), not beside it

    @property
    def name(self) -> str:
        return (
            f"{self.robot}-{self.n_configs}x{self.n_obstacles}"
            + ("" if self.mode == "free" else f"-{self.mode}")
            + (f"-points{self.points // 1000}k" if self.points else "")
            + ("-clutter" if self.clutter else "")
        )


def standard_cases() -> list[Case]:
    """The issue's table: mobile_ur5 16/32/64 x 4/8/16 free, 32 x 8 end_effector, panda 32 x 8."""
    cases = [Case("mobile_ur5", n, m) for n in (16, 32, 64) for m in (4, 8, 16)]
    cases.append(Case("mobile_ur5", 32, 8, "end_effector"))
    cases.append(Case("panda", 32, 8))
    cases += [Case("mobile_ur5", 32, 8, clutter=True), Case("panda", 32, 8, clutter=True)]
    return cases


def extra_cases() -> list[Case]:
    """Cases run only when asked for by name (``--case``): the point-cloud case, 100 000 points."""
    return [Case("mobile_ur5", 32, 1, points=100_000)]


#: The radius of each point of the benchmark's cloud [m] (a depth camera's ~1 cm sampling).
POINT_RADIUS = 0.01


def _obstacles(robot: Robot, plan: np.ndarray, n: int, rng: np.random.Generator, points: int = 0) -> list[Obstacle]:
    """``n`` spheres and boxes beside the planned sweep, within the influence distance of it; or
    one cloud of ``points`` points beside a mobile robot's drive (:func:`synthetic.shelf_points`)."""
    if points:
        cloud = points_geometry(shelf_points(points), "synthetic shelf camera")
        return [Obstacle(name="cloud", shape="points", position=np.zeros(3), radius=POINT_RADIUS, geometry=cloud)]
    mobile = robot.mobile
    out = []
    for k in range(n):
        side = 1.0 if k % 2 == 0 else -1.0
        if mobile:
            x, y, z = rng.uniform(0.2, 3.0), side * rng.uniform(0.85, 1.05), rng.uniform(0.3, 1.1)
        else:
            a = rng.uniform(-1.0, 1.0) + (0.0 if side > 0 else math.pi)
            r = rng.uniform(0.85, 1.05)
            x, y, z = r * math.cos(a), r * math.sin(a), rng.uniform(0.2, 0.9)
        pos = np.array([x, y, z])
        if k % 2 == 0:
            out.append(Obstacle(name=f"s{k}", shape="sphere", radius=rng.uniform(0.08, 0.15), position=pos))
        else:
            out.append(Obstacle(name=f"b{k}", shape="box", size=rng.uniform(0.1, 0.25, 3), position=pos))
    return out


#: Clutter: the gap between an obstacle and the body it is put next to on the plan [m], and
#: the smallest clearance of the whole plan to it (it oscillates by 5 cm).
CLUTTER_GAP = (0.08, 0.16)
CLUTTER_CLEARANCE = 0.06


def _clutter(robot: Robot, plan: np.ndarray, n: int, rng: np.random.Generator) -> list[Obstacle]:
    """``n`` spheres and boxes on the planned sweep: each beside a random point of a random body
    of the plan at a random path parameter, ``CLUTTER_GAP`` away, so the strip has to bend round
    it (well inside d0), yet the plan keeps ``CLUTTER_CLEARANCE`` from it (the strip starts
    certified)."""
    from .distance import spine_distances
    from .kinematics import BatchKinematics
    from .spines import world_ends

    sp = robot.spines
    kin = BatchKinematics(robot, capacity=48)
    u = np.linspace(0.0, 1.0, 48)
    Q = plan[0] + u[:, None] * (plan[1] - plan[0])
    k = kin.compute(Q, jacobians=False)
    A, B = world_ends(sp, k.joint_pos, k.joint_rot)
    bodies = np.flatnonzero(np.linalg.norm(sp.b - sp.a, axis=1) > 0.05)  # links, not the fingers' stubs
    out: list[Obstacle] = []
    while len(out) < n:
        c, s, t = rng.integers(8, 40), rng.choice(bodies), rng.uniform()
        point = A[c, s] + t * (B[c, s] - A[c, s])
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        size = rng.uniform(0.05, 0.12)
        gap = sp.radius[s] + size + rng.uniform(*CLUTTER_GAP)
        pos = point + gap * direction
        if pos[2] < size:  # not under the floor
            continue
        k_ = len(out)
        if k_ % 2 == 0:
            o = Obstacle(name=f"s{k_}", shape="sphere", radius=size, position=pos)
        else:
            o = Obstacle(name=f"b{k_}", shape="box", size=np.full(3, 1.6 * size), position=pos)
        d = spine_distances(A, B, sp.radius, ObstacleSet.from_obstacles([o]))
        if d.clearance.min() >= CLUTTER_CLEARANCE:
            out.append(o)
    return out


def _worlds(obstacles: list[Obstacle], count: int, rng: np.random.Generator) -> list[ObstacleSet]:
    """``count`` worlds in which every obstacle oscillates by a few centimetres."""
    phase = rng.uniform(0, 2 * np.pi, len(obstacles))
    worlds = []
    for k in range(count):
        t = 2 * np.pi * k / 200.0
        moved = [
            o.moved(o.position + 0.05 * np.array([np.sin(t + p), np.cos(t + p), 0.0]))
            for o, p in zip(obstacles, phase, strict=True)
        ]
        worlds.append(ObstacleSet.from_obstacles(moved))
    return worlds


def _floor_ms(robot: Robot, Q: np.ndarray, obstacles: list[Obstacle], repeats: int = 20) -> float:
    """Pinocchio's own batch work for this strip [ms]: Jacobians of every configuration plus
    ``computeDistances`` over all spine capsules x obstacles."""
    model = robot.model
    sp = robot.spines
    gm = pin.GeometryModel()
    spine_ids = []
    for s in range(len(sp.radius)):
        a, b = sp.a[s], sp.b[s]
        length = float(np.linalg.norm(b - a))
        z = (b - a) / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
        R = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), z).matrix()
        placement = pin.SE3(R, (a + b) / 2)
        geom = coal.Capsule(float(sp.radius[s]), max(length, 1e-6))
        spine_ids.append(gm.addGeometryObject(pin.GeometryObject(f"spine{s}", int(sp.joint[s]), placement, geom)))
    obstacle_ids = []
    for o in obstacles:
        if o.shape == "points":  # coal's own point-cloud structure: an octree of voxels of the points' size
            geom = coal.makeOctree(np.ascontiguousarray(o.mesh_or_cloud.vertices), 2.0 * o.radius)
        else:
            geom = coal.Sphere(o.radius) if o.shape == "sphere" else coal.Box(*o.size)
        placement = pin.SE3(wxyz_to_matrix(o.wxyz), o.position)
        obstacle_ids.append(gm.addGeometryObject(pin.GeometryObject(o.name, 0, placement, geom)))
    for s in spine_ids:
        for o in obstacle_ids:
            gm.addCollisionPair(pin.CollisionPair(s, o))
    datas = [model.createData() for _ in Q]
    gdatas = [gm.createData() for _ in Q]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for q, d, gd in zip(Q, datas, gdatas, strict=True):
            pin.computeJointJacobians(model, d, q)
            pin.computeDistances(model, d, gm, gd, q)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def case_strip(
    case: Case, worlds: int, seed: int = 0, robot: Robot | None = None
) -> tuple[ElasticStrip, list[Obstacle], list[ObstacleSet]]:
    """The strip of ``case``, its obstacles and ``worlds`` successive worlds of them (the same
    for the same seed): what :func:`run_case` times, for a script that times it elsewhere
    (``bench/reaction.py`` times the panda 32 x 8 update between its layouts)."""
    rng = np.random.default_rng(seed)
    robot = robot if robot is not None else load_robot(case.robot)
    plan = default_plan(robot, sweep=0.8)
    params = StripParams(min_configs=case.n_configs, max_configs=2 * case.n_configs)
    strip = ElasticStrip(robot, plan, case.n_configs, params, task=case.mode)
    if case.clutter:
        obstacles = _clutter(robot, plan, case.n_obstacles, rng)
    else:
        obstacles = _obstacles(robot, plan, case.n_obstacles, rng, case.points)
    return strip, obstacles, _worlds(obstacles, worlds, rng)


def run_case(case: Case, updates: int = 300, warmup: int = 50, seed: int = 0) -> dict:
    """Time one case; returns the JSON row of ``estrip bench --json``."""
    strip, obstacles, worlds = case_strip(case, warmup + updates, seed)
    robot = strip.robot
    for w in worlds[:warmup]:
        strip.step(w)
    ms = np.empty(updates)
    valid = 0
    sizes = np.empty(updates)
    for k, w in enumerate(worlds[warmup:]):
        t0 = time.perf_counter()
        state = strip.step(w)
        ms[k] = 1e3 * (time.perf_counter() - t0)
        valid += state.valid
        sizes[k] = state.n_configs
    Q = strip.configurations.copy()
    del strip  # the floor's own Data and GeometryData (~0.9 MB per configuration) are not the strip's
    floor = _floor_ms(robot, Q, obstacles)
    median = float(np.median(ms))
    return {
        "name": case.name,
        "robot": case.robot,
        "mode": case.mode,
        "n_configs": case.n_configs,
        "n_obstacles": case.n_obstacles,
        "points": case.points,
        "mean_configs": round(float(sizes.mean()), 1),
        "valid_fraction": round(valid / updates, 3),
        "updates_per_s": round(1e3 / median, 1),
        "update_ms_median": round(median, 4),
        "update_ms_p99": round(float(np.percentile(ms, 99)), 4),
        "floor_ms": round(floor, 4),
        "ratio_to_floor": round(median / floor, 2),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def release_freed_memory() -> None:
    """Hand the heap that earlier cases freed back to the operating system.

    A case's strip, worlds and Pinocchio ``Data`` are freed when it ends (measured: the live heap
    after every case of the standard table is the same 214 MB), but glibc keeps freed pages
    mapped where small live blocks sit above them, so without this the process's RSS rose case
    after case (233 -> 316 MB over the nine free cases) and the bench's peak RSS measured the
    fragmentation of earlier cases rather than the largest case's working set. ``malloc_trim``
    returns those pages; elsewhere than glibc this only collects garbage.
    """
    gc.collect()
    name = ctypes.util.find_library("c")
    if name is None:
        return
    try:
        libc = ctypes.CDLL(name)
        trim = libc.malloc_trim
    except (OSError, AttributeError):  # not glibc (musl, macOS): nothing to trim
        return
    trim.argtypes = [ctypes.c_size_t]
    trim(0)


def run_bench(
    cases: list[Case] | None = None, updates: int = 300, progress: Callable[[str], None] | None = None
) -> dict:
    """Run the cases; the document ``estrip bench --json`` prints."""
    rows = []
    for case in cases or standard_cases():
        if progress is not None:
            progress(case.name)
        release_freed_memory()  # the peak RSS is then the largest case's, not the sum of earlier ones'
        rows.append(run_case(case, updates=updates))
    return {"cases": rows, "paper_rate_hz": list(PAPER_RATE_HZ)}


def format_table(doc: dict) -> str:
    """The human-readable table."""
    head = (
        f"{'case':<30} {'configs':>7} {'obst':>4} {'updates/s':>9} {'median ms':>9} {'p99 ms':>7} "
        f"{'floor ms':>8} {'ratio':>5} {'valid':>5} {'RSS MB':>6}"
    )
    lines = [head, "-" * len(head)]
    for r in doc["cases"]:
        lines.append(
            f"{r['name']:<30} {r['mean_configs']:>7.1f} {r['n_obstacles']:>4d} {r['updates_per_s']:>9.0f} "
            f"{r['update_ms_median']:>9.3f} {r['update_ms_p99']:>7.3f} {r['floor_ms']:>8.3f} "
            f"{r['ratio_to_floor']:>5.1f} {r['valid_fraction']:>5.2f} {r['peak_rss_mb']:>6.0f}"
        )
    lo, hi = doc["paper_rate_hz"]
    lines.append(f"(the paper's 9-DOF strip: {lo:g}-{hi:g} updates/s on an SGI Indigo2)")
    return "\n".join(lines)
