"""One base exception for the library, so callers can catch every user-facing error at once."""

from __future__ import annotations

import reprlib

_SHORT = reprlib.Repr()
_SHORT.maxstring = _SHORT.maxother = 60
_SHORT.maxlist = _SHORT.maxdict = _SHORT.maxtuple = 4
_SHORT.maxlevel = 2


def shown(value: object) -> str:
    """``repr(value)``, shortened: for error messages that quote what a user gave (one short line)."""
    return _SHORT.repr(value)


class EstripError(Exception):
    """Base class of every error the library raises for bad input (never for bugs)."""


class RobotError(EstripError):
    """A robot that is unknown or cannot be built."""


class SceneError(EstripError):
    """A scene file or scene value that is malformed; the message names the offending key."""


class ParameterError(EstripError):
    """A parameter (gain, step, limit) that is NaN, infinite or out of range."""
