"""app/memory.py: cyclic garbage is collected promptly, malloc's arenas are capped (glibc)."""

from __future__ import annotations

import gc
import threading
import time
import weakref

import pytest

from app import memory
from estrip_app.server import AppConfig, EstripApp

from .viser_ws import ViserClient

glibc = pytest.mark.skipif(memory._LIBC is None, reason="not glibc: the malloc settings are no-ops")


class _Holder:
    """A reference cycle holding memory, as a departed client's connection does."""

    def __init__(self):
        self.me = self
        self.payload = bytearray(1 << 20)


def _wait(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def test_the_keeper_collects_cycles_the_collector_would_leave():
    gc.disable()  # only the keeper collects: Python's own collector could come by at any time
    try:
        ref = weakref.ref(_Holder())
        time.sleep(0.1)
        assert ref() is not None  # unreachable, but alive: a cycle waits for a collection
        keeper = memory.MemoryKeeper(period_s=0.05).start()
        try:
            assert _wait(lambda: ref() is None, 5.0), "the keeper did not collect the cycle"
            assert _wait(lambda: keeper.runs >= 2, 5.0)
        finally:
            t = time.monotonic()
            keeper.stop()
            assert time.monotonic() - t < 1.0 and not keeper._thread.is_alive()
        assert keeper.collect_s > 0
    finally:
        gc.enable()


@glibc
def test_arenas_are_capped():
    """Threads that start after limit_arenas share the capped arenas (as viser's pool does)."""
    from tests.soak.memtrace import malloc_heaps

    assert memory.limit_arenas(memory.ARENAS)
    before = malloc_heaps()  # arenas made before (earlier tests' threads) stay, but no new ones

    def allocate():
        keep = [bytearray(4096) for _ in range(100)]
        time.sleep(0.2)
        del keep

    threads = [threading.Thread(target=allocate) for _ in range(8)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    heaps = malloc_heaps()
    assert before is not None and heaps is not None and heaps <= max(before, memory.ARENAS), (before, heaps)


def test_the_app_runs_the_keeper_and_departed_clients_do_not_pile_up():
    """The app's keeper frees what departed websocket clients leave in cycles."""
    app = EstripApp(AppConfig(port=0, light_geometry=True)).start()
    try:
        assert app.memory is not None and app.memory._thread.is_alive()
        app.memory.stop()
        app.memory = memory.MemoryKeeper(period_s=0.2, call=app._on_event_loop).start()  # sooner than the default
        for _ in range(6):
            with ViserClient(app.url) as c:
                c.wait_for(lambda c: c.node("/strip/lines"), 30)

        def connections() -> int:
            return sum(type(o).__name__ == "ServerConnection" for o in gc.get_objects())

        runs = app.memory.runs
        assert _wait(lambda: app.memory.runs >= runs + 2, 5.0)  # they run on viser's event loop
        assert _wait(lambda: connections() == 0, 10.0), f"{connections()} connections of departed clients"
    finally:
        app.stop()
    assert not app.memory._thread.is_alive()
