"""Headless runs of a scene: the world advances in time steps, the strip updates in between."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .obstacles import ObstacleSet
from .robot import load_robot
from .scene import Scene
from .status import Status
from .strip import StripState


def _num(x: float) -> float | None:
    """JSON has no infinity: an unbounded clearance (no obstacle) is written as null."""
    return float(x) if math.isfinite(x) else None


def _task_max(steps: list[dict[str, Any]], key: str = "task_error") -> float | None:
    """The largest task (or base) error over the valid, unsuspended steps, or None without one."""
    errs = [s[key] for s in steps if s.get(key) is not None and s["status"] == Status.VALID]
    return max(errs) if errs else None


def _rounded(x: float | None) -> float | None:
    return None if x is None else round(x, 7)


def run_scene(scene: Scene, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run ``scene`` and return the result document (DESIGN.md "Result file").

    Args:
        scene: a validated scene.
        progress: called as ``progress(done_steps, total_steps)`` after each step.
    """
    robot = load_robot(scene.robot)
    mode = scene.task.mode
    strip = scene.make_strip(robot)
    n_steps = max(1, int(round(scene.duration / scene.dt)))
    steps: list[dict[str, Any]] = []
    update_ms: list[float] = []
    insertions = removals = 0
    min_clearance = math.inf
    state: StripState  # the latest update (updates_per_step >= 1: set before it is read)
    for k in range(n_steps):
        t = (k + 1) * scene.dt
        world = ObstacleSet.from_obstacles(scene.obstacles, t)
        for _ in range(scene.updates_per_step):
            state = strip.step(world)
            update_ms.append(state.update_ms)
            insertions += state.insertions
            removals += state.removals
        min_clearance = min(min_clearance, state.min_clearance)
        configurations = state.configurations
        if scene.execute_speed > 0:
            # The robot moves along the strip just certified in this world (held when invalid).
            strip.advance(scene.execute_speed * scene.dt)
            configurations = strip.configurations
        steps.append(
            {
                "t": round(t, 9),
                "status": state.status,
                "valid": state.valid,
                "configurations": configurations.tolist(),
                "robot_q": configurations[0].tolist(),
                "obstacles": [
                    {"name": o.name, "position": world.centre[i].tolist(), "wxyz": o.wxyz.tolist()}
                    for i, o in enumerate(scene.obstacles)
                ],
                "min_clearance": _num(state.min_clearance),
                "n_configs": state.n_configs,
                "update_ms": round(state.update_ms, 4),
                # DESIGN: task_error is the end-effector task's; the base task's goes to base_error.
                "task_error": _rounded(state.task_error) if mode == "end_effector" else None,
                "base_error": _rounded(state.task_error) if mode == "base" else None,
                "task_error_rot": None if state.task_error_rot is None else round(state.task_error_rot, 7),
                "planner": state.planner,
                "route": state.route,
            }
        )
        if progress is not None:
            progress(k + 1, n_steps)
    median = float(np.median(update_ms))
    reached = bool(np.allclose(strip.robot_q, scene.path[-1], atol=1e-6))
    return {
        "robot": scene.robot_json,
        "joint_names": robot.joint_names,
        "nq": robot.nq,
        "steps": steps,
        "summary": {
            "steps": len(steps),
            "updates": len(update_ms),
            "update_ms_median": round(median, 4),
            "update_ms_p99": round(float(np.percentile(update_ms, 99)), 4),
            "updates_per_s": round(1e3 / median, 1) if median > 0 else None,
            "valid_fraction": round(sum(s["valid"] for s in steps) / len(steps), 4),
            "min_clearance": _num(min_clearance),
            "insertions": insertions,
            "removals": removals,
            "replans": strip.replans,
            "switches": strip.switches,
            "replan_failures": strip.replan_failures,
            "replanning": strip.plan_log,
            "task_error_max": _task_max(steps),
            "base_error_max": _task_max(steps, "base_error"),
            "task_suspended_steps": sum(s["status"] == Status.TASK_SUSPENDED for s in steps),
            "reached_goal": reached if scene.execute_speed > 0 else None,
        },
        # Additive (DESIGN's contract grows by adding keys): the scene the run came from, in the
        # scene file format, its files as absolute paths, so that a replay can draw the obstacles'
        # shapes and certify each step's hulls again (estrip_core.results).
        "scene": scene.to_dict(),
    }


def warm_kernels(steps: int | None = None) -> None:
    """Load every compiled kernel the app uses, compiling (into numba's cache) the missing ones:
    each shipped scene run headless (its first ``steps`` time steps; None: all of it), and the
    bubbles its display draws, which a run never reads (a state computes them when first read).
    A Docker image calls this once at build time, so that a container compiles nothing."""
    import dataclasses

    from .scene import load_scene, shipped_scenes

    for path in shipped_scenes().values():
        scene = load_scene(path)
        if steps is not None:
            scene = dataclasses.replace(scene, duration=steps * scene.dt)
        run_scene(scene)
        strip = scene.make_strip()
        state = strip.step(ObstacleSet.from_obstacles(scene.obstacles, scene.dt))
        _ = state.bubbles.radius  # the display's kernels
        # The self-collision pairs' compiled exact distances, which a run reaches only where
        # the capsules and anchors do not certify a pair (whether it does depends on timing).
        sc, Q = strip.certifier.self_collision, np.asarray(state.configurations[:1])
        if sc.count:
            kin = strip.certifier.kin.compute(Q, jacobians=False)
            sc.exact(Q, np.zeros(sc.count, dtype=np.int64), np.arange(sc.count), (kin.joint_pos, kin.joint_rot))
