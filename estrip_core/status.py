"""The vocabularies of what the strip and its planner report, shared by the library and the app.

Each is a ``str`` enum: a member equals its value (``Status.VALID == "valid"``), prints as it,
and goes into JSON as the bare string, so result files keep the words of DESIGN's contract.
"""

from __future__ import annotations

from enum import Enum


class _Word(str, Enum):
    """A string enum that prints (and formats) as its value."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


class Status(_Word):
    """What a strip update certified (``StripState.status``)."""

    VALID = "valid"
    """Every consecutive pair of configurations is connected: the whole motion is certified free."""
    INVALID = "invalid"
    """Not certified: the robot holds."""
    REPLANNING = "replanning"
    """Not certified, and the global planner is searching a new path."""
    TASK_SUSPENDED = "task_suspended"
    """Certified, but the task of some configuration is suspended or not met within tolerance."""

    @property
    def certified(self) -> bool:
        return self in (Status.VALID, Status.TASK_SUSPENDED)


class PlannerStatus(_Word):
    """What the replanning supervisor is doing (``StripState.planner``)."""

    IDLE = "idle"
    PLANNING = "planning"
    """A search runs in slices between updates."""
    REPLANNED = "replanned"
    """This update re-initialised the strip from a found path."""
    FAILED = "failed"
    """The last search found nothing within its budget; the robot holds and a new one starts later."""


class SearchStatus(_Word):
    """State of one planner search (:class:`~estrip_core.planner.RRTConnect`)."""

    PLANNING = "planning"
    FOUND = "found"
    FAILED = "failed"


class RouteOrigin(_Word):
    """Where the route the strip follows came from (``StripState.route``)."""

    PLAN = "plan"
    """The scene's plan (re-anchored at the robot's configuration)."""
    PLANNER = "planner"
    """A path the planner found (a replan, or an alternative route)."""
    SHORTCUT = "shortcut"
    """The strip itself, with a run of configurations dropped where the hulls certify the shortcut."""
