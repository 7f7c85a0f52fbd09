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
    from estrip_core.bench import Case, run_bench

    run_bench([Case("mobile_ur5", 16, 4, mode) for mode in ("free", "end_effector")], updates=3)
