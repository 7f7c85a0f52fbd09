"""Misbehaving websocket peers for fault tests, on a plain socket (no websocket library).

``RawPeer`` does the HTTP upgrade by hand and then writes whatever frames a test wants,
including invalid ones, and reads nothing unless asked: a client that stalls is one that
never calls :meth:`drain`.
"""

from __future__ import annotations

import base64
import os
import socket

import msgspec
import viser

from .viser_ws import CAMERA

__all__ = ["CAMERA", "RawPeer", "ws_frame"]


def ws_frame(payload: bytes, opcode: int = 2) -> bytes:
    """One masked client frame (opcode 1 text, 2 binary)."""
    mask = os.urandom(4)
    n = len(payload)
    head = bytes([0x80 | opcode])
    if n < 126:
        head += bytes([0x80 | n])
    elif n < 65536:
        head += bytes([0x80 | 126]) + n.to_bytes(2, "big")
    else:
        head += bytes([0x80 | 127]) + n.to_bytes(8, "big")
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    return head + mask + masked


class RawPeer:
    """A websocket client on a bare socket. ``rcvbuf`` shrinks its receive buffer [bytes]."""

    def __init__(self, port: int, rcvbuf: int | None = None, upgrade: bool = True, timeout: float = 10.0):
        self.sock = socket.socket()
        if rcvbuf is not None:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(timeout)
        self.sock.connect(("127.0.0.1", port))
        self.status = b""
        if upgrade:
            key = base64.b64encode(os.urandom(16)).decode()
            self.sock.sendall(
                (
                    f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                    f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                    f"Sec-WebSocket-Protocol: viser-v{viser.__version__}\r\n\r\n"
                ).encode()
            )
            head = b""
            while b"\r\n\r\n" not in head:
                chunk = self.sock.recv(1)
                if not chunk:
                    break
                head += chunk
            self.status = head.split(b"\r\n", 1)[0]

    def send_message(self, message: dict) -> None:
        self.sock.sendall(ws_frame(msgspec.msgpack.encode(message)))

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def drain(self, seconds: float = 0.5) -> int:
        """Read and discard for ``seconds``; the number of bytes read (0: the server closed it)."""
        self.sock.settimeout(seconds)
        total = 0
        try:
            while True:
                chunk = self.sock.recv(65536)
                if not chunk:
                    return total
                total += len(chunk)
        except TimeoutError:
            return total
        except OSError:
            return total

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass
