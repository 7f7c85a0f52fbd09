"""Logging for the app: one format, quiet libraries, and one line for a client's malformed message.

viser decodes every websocket message a client sends; garbage bytes, a text frame, an unknown
message type or a wrong-typed field make its handler raise, and ``websockets`` then closes that
one connection and logs the traceback as "connection handler failed" at ERROR. The server and
every other client are unaffected (tested), so that is a bad client, not a server fault: this
module turns exactly those records into one WARNING line naming the problem. Any other failure
of a connection handler keeps its traceback.
"""

from __future__ import annotations

import logging
import os
import sys
import types
from typing import TextIO

#: The function of viser's that receives and decodes a client's messages
#: (``viser/infra/_infra.py``); an exception raised in it or below comes from the client's bytes.
_DECODER = "_message_consumer"


def _raised_in_decoder(tb: types.TracebackType | None) -> bool:
    while tb is not None:
        if tb.tb_frame.f_code.co_name == _DECODER:
            return True
        tb = tb.tb_next
    return False


class MalformedClientFilter(logging.Filter):
    """Rewrites websockets' "connection handler failed" into a one-line warning when the
    exception was raised while decoding the client's message."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if exc is not None and record.msg == "connection handler failed" and _raised_in_decoder(exc.__traceback__):
            record.msg = "closed a client's connection: it sent a malformed message (%s: %s)"
            record.args = (type(exc).__name__, str(exc)[:200])
            record.exc_info = None
            record.exc_text = None
            record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True


def install_malformed_client_filter() -> None:
    """Attach :class:`MalformedClientFilter` to websockets' server logger (idempotent)."""
    logger = logging.getLogger("websockets.server")
    if not any(isinstance(f, MalformedClientFilter) for f in logger.filters):
        logger.addFilter(MalformedClientFilter())


def configure_logging(level: int = logging.INFO) -> None:
    """``estrip-app``'s logging: timestamps and levels on stderr; libraries at WARNING.

    The handler writes to its own duplicate of file descriptor 2: loading a robot's meshes
    silences fd 2 for a moment (:func:`estrip_core.robot._quiet_stderr`, for the C++ loaders'
    warnings), process-wide, and a line another thread logged meanwhile was lost.
    """
    stream: TextIO
    try:
        stream = os.fdopen(os.dup(sys.stderr.fileno()), "w", buffering=1, encoding="utf-8", errors="replace")
    except (OSError, ValueError):  # stderr is not a file (captured): it cannot be silenced by fd either
        stream = sys.stderr
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=stream)
    for noisy in ("websockets", "viser", "trimesh"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    install_malformed_client_filter()
