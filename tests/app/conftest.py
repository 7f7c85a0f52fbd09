"""Fixtures: a real app in-process on a free port, and headless websocket clients of it."""

from __future__ import annotations

import time

import numpy as np
import pytest

from estrip_app.server import AppConfig, EstripApp

from .viser_ws import ViserClient


@pytest.fixture
def make_app():
    """Start apps with a given config (port 0, light geometry, scripted motion paused); stop them after."""
    apps: list[EstripApp] = []

    def make(**kwargs) -> EstripApp:
        kwargs.setdefault("port", 0)
        kwargs.setdefault("light_geometry", True)
        kwargs.setdefault("animate", False)
        app = EstripApp(AppConfig(**kwargs)).start()
        apps.append(app)
        assert app.wait_ready(20), "the app never published a first state"
        return app

    yield make
    for app in apps:
        app.stop()


@pytest.fixture
def app(make_app) -> EstripApp:
    return make_app()


@pytest.fixture
def client(app):
    with ViserClient(app.url) as c:
        c.wait_for(lambda c: c.node("/strip/lines") and c.gui, 10)
        yield c


def strip_points(c: ViserClient) -> np.ndarray:
    """The streamed strip lines as (N, 2, 3) [m]."""
    n = c.node("/strip/lines")
    assert n is not None, "no strip lines node"
    return np.asarray(n["props"]["points"], float).reshape(-1, 2, 3)


def wait_until(predicate, timeout: float = 10.0, period: float = 0.01):
    """Poll ``predicate`` until truthy (returns it) or fail."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(period)
    raise AssertionError(f"condition not met within {timeout} s")
