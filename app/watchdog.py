"""Drop clients that stopped reading (a laptop asleep with the tab open, a wedged peer).

viser sends each client its own stream; a client that stops reading fills the socket, then the
transport's write buffer, and its sender waits forever: websockets' keepalive ping queues behind
that send, so the connection is never timed out, and a server stop would wait for its close
handshake. The watchdog samples every connection's write buffer: a non-empty buffer that has not
shrunk for ``timeout_s`` means nothing is being read. It logs that, once, and aborts the
connection (viser then cleans the client up as for any disconnect); the others never notice.

It reads viser's private ``_websock_server._live_connections`` (viser is pinned to 1.1.x in
pyproject; tests/app/test_faults.py fails if that ever changes).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import viser

log = logging.getLogger("estrip.app")


@dataclass
class _Backlog:
    size: int  # bytes waiting in the transport's write buffer at the last sample
    since: float  # monotonic time since when it has not shrunk [s]


def _live_connections(server: viser.ViserServer) -> dict:
    return dict(server._websock_server._live_connections)


def abort_all(server: viser.ViserServer) -> None:
    """Abort every client connection now (at shutdown: no close handshake to wait for)."""
    loop = server._websock_server._background_event_loop
    if loop is None or loop.is_closed():
        return
    for connection in _live_connections(server).values():
        try:
            loop.call_soon_threadsafe(connection.transport.abort)
        except RuntimeError:  # the event loop closed meanwhile
            return


class StalledClientWatchdog:
    """A daemon thread that aborts connections whose write buffer is stuck for ``timeout_s`` [s]."""

    def __init__(self, server: viser.ViserServer, timeout_s: float = 20.0, period_s: float = 0.5):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s!r}")
        self.server = server
        self.timeout_s = timeout_s
        self.period_s = period_s
        self.dropped = 0
        self._backlogs: dict[int, _Backlog] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="StalledClientWatchdog", daemon=True)

    def start(self) -> StalledClientWatchdog:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.check(time.monotonic())
            except Exception:  # noqa: BLE001 - the watchdog must outlive any one bad sample
                log.exception("stalled-client check failed")

    def check(self, now: float) -> None:
        """One sample of every connection; abort those stuck longer than ``timeout_s``."""
        connections = _live_connections(self.server)
        for client_id in list(self._backlogs):
            if client_id not in connections:
                del self._backlogs[client_id]
        loop = self.server._websock_server._background_event_loop
        if loop is None:  # not serving yet (or any more): no connection to sample
            return
        for client_id, connection in connections.items():
            transport = connection.transport
            size = transport.get_write_buffer_size() if not transport.is_closing() else 0
            backlog = self._backlogs.get(client_id)
            if size == 0 or backlog is None or size < backlog.size:
                self._backlogs[client_id] = _Backlog(size, now)
                continue
            backlog.size = size
            if now - backlog.since >= self.timeout_s:
                log.warning(
                    "client %d stopped reading (%d bytes unsent for %.0f s); closing its connection",
                    client_id,
                    size,
                    now - backlog.since,
                )
                self.dropped += 1
                del self._backlogs[client_id]
                loop.call_soon_threadsafe(transport.abort)
