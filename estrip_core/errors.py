"""One base exception for the library, so callers can catch every user-facing error at once."""

from __future__ import annotations


class EstripError(Exception):
    """Base class of every error the library raises for bad input (never for bugs)."""


class RobotError(EstripError):
    """A robot that is unknown or cannot be built."""


class SceneError(EstripError):
    """A scene file or scene value that is malformed; the message names the offending key."""


class ParameterError(EstripError):
    """A parameter (gain, step, limit) that is NaN, infinite or out of range."""
