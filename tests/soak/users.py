"""What a soak user does, the same whether sent over the websocket or applied in-process.

The unloaded reference of the soak is measured with this same user model driving the Inbox
directly (no client connected), so the loaded and unloaded phases see the same kind of world
changes and the rate comparison measures the cost of the clients, not of a different world.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

import numpy as np

from estrip_app.panel import GAIN_SLIDERS

#: Where users drop obstacles: a box around the shipped scenes' paths [m].
DRAG_LOW = np.array([-0.5, -1.5, 0.0])
DRAG_HIGH = np.array([4.0, 1.5, 1.8])

#: The gains users move, by parameter name, and the range each is moved in: half to twice the
#: default, as users tune. (Every value a slider can send, extremes and garbage included, is
#: the fuzz suite's job, tests/fuzz.)
GAIN_RANGES = {"k_c": (0.5, 2.0), "k_r": (0.5, 2.0), "d0": (0.15, 0.6), "k_posture": (0.025, 0.1), "step": (5.0, 20.0)}

#: Seconds between one user's actions: uniform in this range (mean 0.14 s).
PAUSE = (0.03, 0.25)


def slider_label(param: str) -> str:
    """The panel's label of a gain's slider."""
    return GAIN_SLIDERS[param][0]


@dataclass(frozen=True)
class Action:
    """One user action: ``kind`` is "drag" (``name`` to ``position``), "gain" (``name`` to
    ``value``), "reset", or with edits "add" / "remove" (``name``)."""

    kind: str
    name: str = ""
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    value: float = 0.0


def next_action(rng: random.Random, obstacles: list[str], edits: bool = False) -> Action:
    """Mostly drags and gain moves, now and then a reset; with ``edits`` also adding and
    removing obstacles (which changes the problem size, hence the loop rate)."""
    r = rng.random()
    if r < 0.55 and obstacles:
        p = DRAG_LOW + (DRAG_HIGH - DRAG_LOW) * np.array([rng.random() for _ in range(3)])
        return Action("drag", rng.choice(obstacles), tuple(float(v) for v in p))
    if r < 0.97 or (not edits and r < 0.99):
        name = rng.choice(list(GAIN_RANGES))
        lo, hi = GAIN_RANGES[name]
        return Action("gain", name, value=lo + (hi - lo) * rng.random())
    if r < 0.99:
        if len(obstacles) < 6:
            return Action("add")
        return Action("remove", rng.choice(obstacles))
    return Action("reset")
