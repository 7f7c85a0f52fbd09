"""Shared fixtures: robots are loaded once per test session."""

from __future__ import annotations

import pytest

from estrip_core import load_robot


@pytest.fixture(scope="session")
def mobile_ur5():
    return load_robot("mobile_ur5")


@pytest.fixture(scope="session")
def ur5():
    return load_robot("ur5")


@pytest.fixture(scope="session")
def panda():
    return load_robot("panda")


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Compile (or load from numba's cache) every strip kernel before any test runs, so that no
    test's time limit, and no server a test starts, pays the first compilation (~7 s)."""
    import numpy as np

    from estrip_core import ElasticStrip, Obstacle, ObstacleSet, default_plan
    from estrip_core.bench import Case, run_bench
    from estrip_core.meshes import mesh_geometry, points_geometry

    run_bench([Case("mobile_ur5", 16, 4, mode) for mode in ("free", "end_effector")], updates=3)
    # The mesh and point-cloud kernels too (hierarchy build and queries, in a strip update).
    tetra = mesh_geometry(np.eye(4, 3), np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]))
    world = ObstacleSet.from_obstacles(
        [
            Obstacle("mesh", "mesh", position=np.array([1.0, 1.0, 0.5]), geometry=tetra),
            Obstacle(
                "cloud", "points", position=np.array([1.0, -1.0, 0.5]), radius=0.01, geometry=points_geometry(np.eye(3))
            ),
        ]
    )
    robot = load_robot("mobile_ur5")
    ElasticStrip(robot, default_plan(robot), 8).step(world)
