"""A raw websocket client of a viser server, for headless tests (no browser).

It speaks viser's internal wire protocol (pinned with viser's minor version in pyproject):
server frames are ``[u64 msgpack size][u64 zstd size][zstd msgpack][8-aligned raw buffers]``,
the msgpack ``{"messages": [...], "binaryBufferLengths": [...]}`` with numpy arrays replaced by
``{"__binary_index": i, "dtype": ...}``; the client sends plain msgpack dicts with a ``type``.
A client is registered only after its first ``ViewerCameraMessage``.

The client keeps what a browser would hold: the latest props of each scene node (creation
messages plus ``SceneNodeUpdateMessage``s), each GUI component by uuid, and every message
with its arrival time.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np
import viser
import websockets.exceptions
import websockets.sync.client
import zstandard

#: What a browser sends first; viser registers a client only after it.
CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [0.0, -3.0, 2.0],
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 480,
    "image_width": 640,
    "look_at": [1.5, 0.0, 0.5],
    "up_direction": [0.0, 0.0, 1.0],
}


def _resolve(obj: Any, buffers: list[memoryview]) -> Any:
    """Replace binary placeholders by numpy arrays (copies: the frame is released)."""
    if isinstance(obj, dict):
        if "__binary_index" in obj and "dtype" in obj:
            return np.frombuffer(buffers[obj["__binary_index"]], dtype=np.dtype(obj["dtype"])).copy()
        return {k: _resolve(v, buffers) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_resolve(v, buffers) for v in obj]
    return obj


def decode_frame(frame: bytes) -> list[dict[str, Any]]:
    """The messages of one server frame."""
    inner_size = int.from_bytes(frame[0:8], "little")
    compressed_size = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + compressed_size], max_output_size=inner_size)
    payload = msgspec.msgpack.decode(inner)
    offset = 16 + compressed_size
    view = memoryview(frame)
    buffers = []
    for n in payload.get("binaryBufferLengths", []):
        offset += (8 - offset % 8) % 8
        buffers.append(view[offset : offset + n])
        offset += n
    return [_resolve(m, buffers) for m in payload["messages"]]


class ViserClient:
    """One headless client. Use as a context manager, or call :meth:`close`."""

    def __init__(self, url: str, register: bool = True, timeout: float = 10.0):
        ws_url = url.replace("http://", "ws://")
        self.ws = websockets.sync.client.connect(
            ws_url, subprotocols=[f"viser-v{viser.__version__}"], open_timeout=timeout, max_size=None
        )
        self._lock = threading.RLock()  # predicates of wait_for call the accessors below
        self._cond = threading.Condition(self._lock)
        self.nodes: dict[str, dict[str, Any]] = {}  # scene node name -> {"type", "props", "updated"}
        self.gui: dict[str, dict[str, Any]] = {}  # uuid -> the creation message, updated in place
        self.messages: list[tuple[float, dict[str, Any]]] = []
        self.closed = False
        self.error: Exception | None = None
        self.frames = 0  # server frames received
        #: False: frames are only counted, not decoded (a load generator's client, once it has
        #: the scene: a browser decodes on its own machine, not on the server's).
        self.decode = True
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        if register:
            self.send_camera()

    # -- receiving ------------------------------------------------------------------------
    def _read(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, str):
                    continue
                self.frames += 1
                if not self.decode:
                    continue
                now = time.monotonic()
                for m in decode_frame(frame):
                    self._apply(now, m)
        except websockets.exceptions.ConnectionClosed:
            pass  # closed by us or by the server
        except Exception as exc:  # noqa: BLE001 - a decoding bug must be visible to the test
            self.error = exc
            raise
        finally:
            with self._cond:
                self.closed = True
                self._cond.notify_all()

    def _apply(self, now: float, m: dict[str, Any]) -> None:
        with self._cond:
            self.messages.append((now, m))
            t = m.get("type", "")
            if "props" in m and "name" in m and t != "TransformControlsUpdateMessage":
                self.nodes[m["name"]] = {"type": t, "props": dict(m["props"]), "updated": now}
            elif t == "SceneNodeUpdateMessage" and m["name"] in self.nodes:
                self.nodes[m["name"]]["props"].update(m["updates"])
                self.nodes[m["name"]]["updated"] = now
            elif t in ("SetPositionMessage", "SetOrientationMessage") and m["name"] in self.nodes:
                key = "position" if t == "SetPositionMessage" else "wxyz"
                self.nodes[m["name"]][key] = np.asarray(m[key], float)
                self.nodes[m["name"]]["updated"] = now
            elif t == "RemoveSceneNodeMessage":
                self.nodes.pop(m["name"], None)
            elif t == "GuiRemoveMessage":
                self.gui.pop(m["uuid"], None)
            elif "uuid" in m and "props" in m and t != "NotificationShowMessage":
                self.gui[m["uuid"]] = {**m, "props": dict(m["props"])}
            elif t == "GuiUpdateMessage" and m["uuid"] in self.gui:
                g = self.gui[m["uuid"]]
                for k, v in m["updates"].items():
                    if k == "value":
                        g["value"] = v
                    else:
                        g["props"][k] = v
            self._cond.notify_all()

    def wait_for(self, predicate: Callable[[ViserClient], Any], timeout: float = 10.0) -> Any:
        """Wait until ``predicate(self)`` is truthy; return its value, or raise TimeoutError."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                value = predicate(self)
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"condition not met within {timeout:.1f} s")
                self._cond.wait(min(left, 0.05))

    def node(self, name: str) -> dict[str, Any] | None:
        with self._lock:
            n = self.nodes.get(name)
            return None if n is None else {**n, "props": dict(n["props"])}

    def gui_by_label_or_none(self, label: str) -> dict[str, Any] | None:
        """The GUI component whose label is ``label`` now (labels can change), or None."""
        with self._lock:
            for g in self.gui.values():
                if g["props"].get("label") == label:
                    return g
        return None

    def gui_by_label(self, label: str) -> dict[str, Any]:
        g = self.gui_by_label_or_none(label)
        if g is None:
            raise KeyError(label)
        return g

    def notifications(self) -> list[dict[str, Any]]:
        """Notifications shown so far, as their props (``title``, ``body``, ...)."""
        with self._lock:
            return [m["props"] for _, m in self.messages if m.get("type") == "NotificationShowMessage"]

    def html(self) -> str:
        """The content of every HTML component, joined (the app's status badge is one)."""
        with self._lock:
            return "\n".join(g["props"].get("content", "") for g in self.gui.values() if g["type"] == "GuiHtmlMessage")

    # -- sending ----------------------------------------------------------------------------
    def send(self, message: dict[str, Any]) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def send_camera(self) -> None:
        self.send(CAMERA)

    def set_gui(self, label: str, value: Any) -> None:
        """What a browser sends when a widget changes (a button click is ``True``)."""
        self.send({"type": "GuiUpdateMessage", "uuid": self.gui_by_label(label)["uuid"], "updates": {"value": value}})

    def drag(self, name: str, position, wxyz=(1.0, 0.0, 0.0, 0.0)) -> None:
        """A whole gizmo drag: start, one pose update, end."""
        self.send({"type": "TransformControlsDragStartMessage", "name": name, "owner": ""})
        self.send(
            {
                "type": "TransformControlsUpdateMessage",
                "name": name,
                "wxyz": [float(v) for v in wxyz],
                "position": [float(v) for v in position],
                "owner": "",
            }
        )
        self.send({"type": "TransformControlsDragEndMessage", "name": name, "owner": ""})

    def close(self) -> None:
        try:
            self.ws.close()
        finally:
            self._reader.join(2.0)

    def __enter__(self) -> ViserClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
