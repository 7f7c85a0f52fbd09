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
