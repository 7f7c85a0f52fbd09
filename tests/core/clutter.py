"""Layouts of issue 13's clutter family for the tests: a Panda between eight spheres while one
more descends through the workspace by 1 cm per frame (``bench/reaction.py`` makes them)."""

from __future__ import annotations

import numpy as np

from estrip_core import ElasticStrip, Obstacle, ObstacleSet

from .judge import Judge

#: A sphere: radius [m], centre [m].
Sphere = tuple[float, tuple[float, float, float]]


def falling_world(spheres: tuple[Sphere, ...], falling: Sphere, frame: int) -> list[Obstacle]:
    """The obstacles of ``frame``: the static spheres and the falling one, 1 cm lower per frame."""
    (x, y, z), r = falling[1], falling[0]
    balls = [*spheres, (r, (x, y, z - 0.01 * frame))]
    return [Obstacle(name=f"s{k}", shape="sphere", radius=r, position=np.array(c)) for k, (r, c) in enumerate(balls)]


def certified_sizes(
    robot, strip: ElasticStrip, spheres: tuple[Sphere, ...], falling: Sphere, frames: int, max_updates: int
) -> list[int]:
    """The strip's size in each frame, stepped until certified (at most ``max_updates`` updates;
    every frame must be certified); every 10th frame's strip is judged free of collision."""
    sizes = []
    for frame in range(frames):
        obstacles = falling_world(spheres, falling, frame)
        world = ObstacleSet.from_obstacles(obstacles)
        for _ in range(max_updates):
            state = strip.step(world)
            if state.valid:
                break
        assert state.valid, f"frame {frame} not certified"
        sizes.append(state.n_configs)
        if frame % 10 == 0:
            assert not Judge(robot, obstacles).strip_collides(np.asarray(state.configurations), samples=3)
    return sizes
