"""Faults from the network side: garbage bytes and clients that stop reading.

Each must be survived (the loop and the publisher go on), reported (a log line), and harm no one
else: a healthy client keeps receiving a live strip and a newcomer still gets the whole scene.
Step exceptions and failing robot loads are covered in test_server.py.
"""

from __future__ import annotations

import logging
import os
import time

import msgspec

from .conftest import wait_until
from .raw_ws import CAMERA, RawPeer, ws_frame
from .viser_ws import ViserClient


def assert_everyone_else_is_fine(app, client, seconds: float = 1.0) -> None:
    """The loop runs, frames flow to ``client`` without a publishing error, a newcomer gets the whole scene."""
    seq, frames, errors = app.loop.latest.seq, app.publisher.frames, app.publisher.errors
    t = time.monotonic()
    client.wait_for(lambda c: c.node("/strip/lines")["updated"] > t, timeout=5)
    wait_until(lambda: app.loop.latest.seq > seq + 50 and app.publisher.frames > frames + int(10 * seconds))
    assert app.loop.running and app.publisher.errors == errors
    with ViserClient(app.url) as late:
        late.wait_for(lambda c: c.node("/strip/lines") and c.node("/robot/0") and c.gui, 10)


def test_garbage_bytes_close_only_that_connection_with_one_log_line(app, client, caplog):
    caplog.set_level(logging.WARNING, logger="websockets.server")
    garbage = [
        ws_frame(os.urandom(2000)),  # binary frame that is not msgpack
        ws_frame(b"\xff\xfe not even utf-8", opcode=1),  # text frame
        ws_frame(msgspec.msgpack.encode({"type": "NoSuchMessage", "x": 1})),  # unknown type
        ws_frame(msgspec.msgpack.encode([1, 2, 3])),  # msgpack, but not a message
        ws_frame(msgspec.msgpack.encode({"type": "ViewerCameraMessage", "fov": "wide"})),  # wrong field types
        os.urandom(4000),  # not websocket frames at all
    ]
    for data in garbage:
        peer = RawPeer(app.port)
        assert peer.status.startswith(b"HTTP/1.1 101"), peer.status
        peer.send_message(CAMERA)
        peer.send_raw(data)
        deadline = time.monotonic() + 5
        while peer.drain(0.2) and time.monotonic() < deadline:
            pass  # the server closes the connection: reads end with 0 bytes
        assert time.monotonic() < deadline, f"the server kept a connection open after {data[:20]!r}"
        peer.close()
    not_http = RawPeer(app.port, upgrade=False)  # garbage instead of an HTTP request
    not_http.send_raw(os.urandom(3000) + b"\r\n\r\n")
    not_http.drain(1.0)
    not_http.close()
    assert_everyone_else_is_fine(app, client)
    records = [r for r in caplog.records if r.name == "websockets.server"]
    malformed = [r for r in records if "malformed message" in r.getMessage()]
    assert len(malformed) >= 4, [r.getMessage() for r in records]
    assert all(r.levelno == logging.WARNING and r.exc_info is None for r in malformed)
    assert not [r for r in records if r.levelno >= logging.ERROR], [r.getMessage() for r in records]


def test_clients_that_stop_reading_are_dropped_and_harm_nobody(make_app, caplog):
    caplog.set_level(logging.WARNING, logger="estrip.app")
    app = make_app(animate=True, stall_timeout_s=3.0)  # the ball moves: a steady stream to every client
    with ViserClient(app.url) as client:
        client.wait_for(lambda c: c.node("/strip/lines"), 10)
        stalled = [RawPeer(app.port, rcvbuf=4096) for _ in range(3)]
        for peer in stalled:
            peer.send_message(CAMERA)  # registered, then never read from again
        wait_until(lambda: len(app.server.get_clients()) == 4, 10)
        t0, n0 = time.monotonic(), len(client.messages)
        time.sleep(4.0)
        # The healthy client kept a live stream meanwhile (the display runs at 30 Hz).
        updates = [m for t, m in client.messages[n0:] if m.get("name") == "/strip/lines"]
        assert len(updates) / (time.monotonic() - t0) > 15, f"{len(updates)} strip updates in 4 s"
        # The stalled ones were noticed, reported and disconnected.
        wait_until(lambda: len(app.server.get_clients()) == 1, 60)  # their socket buffers fill first
        stalls = [r for r in caplog.records if "stopped reading" in r.getMessage()]
        assert len(stalls) == 3, [r.getMessage() for r in caplog.records]
        assert_everyone_else_is_fine(app, client)
        for peer in stalled:
            peer.close()


def test_stop_is_quick_with_a_client_that_does_not_read(make_app):
    app = make_app(animate=True)
    peer = RawPeer(app.port, rcvbuf=4096)
    peer.send_message(CAMERA)
    wait_until(lambda: len(app.server.get_clients()) == 1, 10)
    time.sleep(2.0)  # let its buffers fill
    t = time.monotonic()
    app.stop()
    assert time.monotonic() - t < 2.0
    peer.close()


def test_a_frame_that_keeps_failing_is_logged_once_and_drawing_resumes(app, client, caplog, monkeypatch):
    caplog.set_level(logging.ERROR, logger="estrip.app")
    real = app.view.update

    def broken(*args, **kwargs):
        raise RuntimeError("injected drawing fault")

    monkeypatch.setattr(app.view, "update", broken)
    wait_until(lambda: app.publisher.errors >= 20, 10)  # two-thirds of a second at 30 Hz
    reports = [r for r in caplog.records if "publishing a frame failed" in r.getMessage()]
    assert len(reports) == 1 and reports[0].exc_info is not None  # the first, with its traceback
    monkeypatch.setattr(app.view, "update", real)
    assert_everyone_else_is_fine(app, client)
