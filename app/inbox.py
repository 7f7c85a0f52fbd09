"""The Inbox: where GUI and drag callbacks leave what the user wants, for the loop to read.

Callbacks run on viser's threads, concurrently with each other and with the loop. They never
touch the strip or the 3D scene; they replace whole values here under a lock held for
microseconds (a dragged pose is one value: position and orientation together, never one then the
other; a refused pose is a request to put its gizmo back). The loop takes one consistent
:class:`Controls` value per update and hands it on in its snapshot: latest value wins.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

import numpy as np

from estrip_core import Obstacle, SceneError, StripParams

#: Obstacles must stay within this distance of the origin [m] (a pose beyond is a client bug).
WORKSPACE_LIMIT = 50.0


@dataclass(frozen=True)
class BuildRequest:
    """A request to replace what the loop runs (a scene preset, another robot, another task mode).

    Attributes:
        ident: increasing request number; only the newest request is ever adopted.
        label: what is being built, for the status line.
        build: builds the new setup (slow: robot load, strip construction); runs off the loop.
        keep_world: True to keep the obstacles and gains the user has now (robot switch);
            False to take the new scene's (preset load).
    """

    ident: int
    label: str
    build: Callable[[], Any]
    keep_world: bool


@dataclass(frozen=True)
class Controls:
    """Everything the user controls, one consistent value per loop update.

    Attributes:
        obstacles: the obstacles as placed (with their scripted motion unless dragged).
        world_version: increases whenever ``obstacles`` changes (the loop rebuilds its world).
        params: strip gains, validated.
        animate: whether scripted obstacle motion plays.
        reset: number of reset requests so far (the loop resets when it grows).
        build: the newest pending build request, or None.
        executing: whether the robot moves along the strip (play / pause).
        replan: number of replanning requests so far.
        restores: per obstacle name, how many poses sent for its gizmo were refused so far. The
            publisher puts a gizmo back at its obstacle's pose (from these controls) when its
            count grows: the refusing callback itself never touches the gizmo.
        version: increases with every change of any field (the panel shows values from the
            newest controls it has seen, never from older ones).
    """

    obstacles: tuple[Obstacle, ...]
    world_version: int
    params: StripParams
    animate: bool
    reset: int
    build: BuildRequest | None
    executing: bool = False
    replan: int = 0
    restores: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))
    version: int = 0


def check_pose(position: Any, wxyz: Any) -> tuple[np.ndarray, np.ndarray]:
    """A dragged pose as float arrays, or SceneError saying what is wrong with it.

    Args:
        position: (3,) [m], within ``WORKSPACE_LIMIT`` of the origin.
        wxyz: (4,) quaternion, not zero (normalised here).
    """
    try:
        p = np.asarray(position, dtype=float).reshape(3)
        q = np.asarray(wxyz, dtype=float).reshape(4)
    except (TypeError, ValueError):
        raise SceneError("a pose needs a position (x, y, z) and a quaternion (w, x, y, z)") from None
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise SceneError("pose is not finite (NaN or infinity)")
    if np.linalg.norm(p) > WORKSPACE_LIMIT:
        raise SceneError(f"position is more than {WORKSPACE_LIMIT:g} m from the origin")
    n = np.linalg.norm(q)
    if n < 1e-9:
        raise SceneError("orientation quaternion is zero")
    return p, q / n


class Inbox:
    """Thread-safe store of the user's latest wishes. Every method holds the lock briefly.

    Each change replaces the whole :class:`Controls` value (``version`` one higher; ``world_version``
    too when the obstacles change), so a snapshot is never half of one change.
    """

    def __init__(self, obstacles: tuple[Obstacle, ...], params: StripParams, animate: bool = True):
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._c = Controls(
            obstacles=tuple(obstacles), world_version=0, params=params, animate=animate, reset=0, build=None
        )

    def snapshot(self) -> Controls:
        """The current controls (a frozen value; safe to keep)."""
        with self._lock:
            return self._c

    def _commit(self, **changes: Any) -> Controls:
        """Replace the controls with ``changes`` applied (call with the lock held)."""
        if "obstacles" in changes:
            changes["world_version"] = self._c.world_version + 1
        self._c = replace(self._c, version=self._c.version + 1, **changes)
        return self._c

    # -- gains -------------------------------------------------------------------------------
    def set_param(self, name: str, value: float) -> Controls:
        """Replace one gain; returns the new controls. Raises ParameterError (nothing changes) for a
        bad name or value."""
        with self._lock:
            return self._commit(params=self._c.params.replace(**{name: value}))

    def set_params(self, params: StripParams) -> None:
        with self._lock:
            self._commit(params=params)

    # -- obstacles ---------------------------------------------------------------------------
    def move_obstacle(self, name: str, position: Any, wxyz: Any) -> Obstacle:
        """Place obstacle ``name`` at a whole new pose; it stops following its script.

        Raises:
            SceneError: unknown name or bad pose (nothing changes).
        """
        p, q = check_pose(position, wxyz)
        with self._lock:
            obstacles = list(self._c.obstacles)
            for i, o in enumerate(obstacles):
                if o.name == name:
                    obstacles[i] = replace(o.moved(p, q), motion=None)
                    break
            else:
                raise SceneError(f"no obstacle named {name!r}")
            self._commit(obstacles=tuple(obstacles))
            return obstacles[i]

    def refuse_pose(self, name: str) -> None:
        """A pose sent for the gizmo of ``name`` was refused: ask the publisher to put that gizmo
        back where the obstacle is, for every browser (the obstacle itself does not change)."""
        with self._lock:
            restores = dict(self._c.restores)
            restores[name] = restores.get(name, 0) + 1
            self._commit(restores=MappingProxyType(restores))

    def add_obstacle(self, obstacle: Obstacle) -> Controls:
        """Add an obstacle; its name must be new (SceneError otherwise). Returns the new controls."""
        check_pose(obstacle.position, obstacle.wxyz)
        with self._lock:
            if any(o.name == obstacle.name for o in self._c.obstacles):
                raise SceneError(f"an obstacle named {obstacle.name!r} exists already")
            return self._commit(obstacles=(*self._c.obstacles, obstacle))

    def remove_obstacle(self, name: str) -> Controls:
        """Remove obstacle ``name`` (SceneError when there is none). Returns the new controls."""
        with self._lock:
            kept = tuple(o for o in self._c.obstacles if o.name != name)
            if len(kept) == len(self._c.obstacles):
                raise SceneError(f"no obstacle named {name!r}")
            return self._commit(obstacles=kept)

    def unique_name(self, stem: str) -> str:
        """A fresh obstacle name ``stem_N``."""
        with self._lock:
            names = {o.name for o in self._c.obstacles}
        for k in itertools.count(1):
            if f"{stem}_{k}" not in names:
                return f"{stem}_{k}"
        raise AssertionError("unreachable")

    # -- modes and commands --------------------------------------------------------------------
    def set_animate(self, on: bool) -> None:
        with self._lock:
            self._commit(animate=bool(on))

    def set_executing(self, on: bool) -> None:
        with self._lock:
            self._commit(executing=bool(on))

    def request_replan(self) -> None:
        with self._lock:
            self._commit(replan=self._c.replan + 1)

    def request_reset(self) -> None:
        """Back to the plan; the robot stops there (play starts it again)."""
        with self._lock:
            self._commit(reset=self._c.reset + 1, executing=False)

    def request_build(self, label: str, build: Callable[[], Any], keep_world: bool) -> int:
        """Ask the loop to build and adopt a new setup; a newer request supersedes this one."""
        with self._lock:
            ident = next(self._ids)
            self._commit(build=BuildRequest(ident, label, build, keep_world))
            return ident

    def finish_build(self, ident: int, obstacles: tuple[Obstacle, ...] | None, params: StripParams | None) -> None:
        """Called by the loop when request ``ident`` is done: clear it and, for a preset, take its world."""
        with self._lock:
            changes: dict[str, Any] = {"executing": False}  # a new strip: the robot at rest at its start
            if self._c.build is not None and self._c.build.ident == ident:
                changes["build"] = None
            if obstacles is not None:  # a preset: its world
                changes["obstacles"] = tuple(obstacles)
            if params is not None:
                changes["params"] = params
            self._commit(**changes)
