"""The application object: one viser server, one Inbox, one StripLoop, one Publisher.

It wires the one-way data path once, at start: the panel's widgets and the scene view's gizmos
get their callbacks (which write to the Inbox), the loop reads the Inbox and publishes
snapshots, the publisher draws those snapshots into the view and the panel's status.

Tests use it in-process on port 0::

    app = EstripApp(AppConfig(port=0))
    app.start()
    ...  # connect to app.url
    app.stop()
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import viser

from estrip_core import ResultReplay, RobotSpec, load_result, load_scene

from .camera import DEFAULT_FRAMING, Framing, framing, gizmo_floor
from .drawing import Display, SceneView
from .inbox import Inbox
from .logs import install_malformed_client_filter
from .loop import StripLoop
from .memory import MemoryKeeper, limit_arenas
from .panel import Panel, preparing_html
from .publisher import Publisher
from .replay import Feed
from .replay_panel import ReplayPanel
from .setups import build_setup, initial_scene
from .snapshot import LoopSnapshot
from .watchdog import StalledClientWatchdog, abort_all

log = logging.getLogger("estrip.app")


@dataclass(frozen=True)
class AppConfig:
    """How the app is served.

    Attributes:
        host: interface to bind; loopback by default (viser has no authentication).
        port: TCP port; 0 picks a free one (tests).
        robot: robot to run, a name or a file robot (None: the scene's).
        scene: scene file (None: the default shipped scene).
        light_geometry: show collision meshes instead of visual meshes (slow machines).
        max_rate_hz: optional cap on the strip update rate [Hz] (None: as fast as it can).
        display_hz: browser update rate [Hz].
        animate: play the scene's scripted obstacle motion from the start.
        stall_timeout_s: a client whose unsent data has not shrunk for this long [s] has
            stopped reading; its connection is closed (app/watchdog.py).
        replay: a result file of ``estrip run`` to show first, step by step (app/replay.py); the
            live strip runs its scene once the replay is closed. With it, ``scene`` is the scene
            the result was run from, used in place of the one the file carries (a result written
            before results carried their scene needs it).
    """

    host: str = "127.0.0.1"
    port: int = 8080
    robot: str | RobotSpec | None = None
    scene: str | Path | None = None
    light_geometry: bool = False
    max_rate_hz: float | None = None
    display_hz: float = 30.0
    animate: bool = True
    stall_timeout_s: float = 20.0
    replay: str | Path | None = None


def _place_camera(client: viser.ClientHandle, view: Framing) -> None:
    """Point one browser's camera as ``view`` says (position first: viser moves the look-at
    point with it, so the look-at is set after)."""
    client.camera.position = view.position
    client.camera.look_at = view.look_at


class EstripApp:
    """The running app. ``start()`` returns once the server listens; it never waits for a browser."""

    def __init__(self, config: AppConfig | None = None):
        self.config = config or AppConfig()
        self.server: viser.ViserServer | None = None
        self.loop: StripLoop | None = None
        self.publisher: Publisher | None = None
        self.panel: Panel | None = None
        self.view: SceneView | None = None
        self.inbox: Inbox | None = None
        self.watchdog: StalledClientWatchdog | None = None
        self.feed: Feed | None = None
        self.replay_panel: ReplayPanel | None = None
        self.memory: MemoryKeeper | None = None
        # The view a browser gets on connecting: the shipped scenes' until the first scene is
        # shown, then that scene's (see _reframe).
        self._framing = DEFAULT_FRAMING

    @property
    def port(self) -> int:
        assert self.server is not None, "not started"
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.config.host if self.config.host not in ("0.0.0.0", "::") else "127.0.0.1"
        return f"http://{host}:{self.port}"

    def start(self) -> EstripApp:
        """Load the scene (raises EstripError for a bad one, before anything listens), serve
        (status "preparing"), build the first strip (EstripError: the server stops again), then
        hand the page to the panel and start the loop and the publisher."""
        replay = self._replay()
        if replay is not None and self.config.robot is None:
            scene = replay.scene  # back to live: the scene just watched
        else:
            scene = initial_scene(self.config.scene, self.config.robot)
        limit_arenas()  # before the threads: memory stays flat over days (app/memory.py)
        install_malformed_client_filter()
        # Serve at once, saying "preparing", while the first strip is built: on a fresh install
        # its kernels compile first (seconds), and a browser opened meanwhile must not find nothing.
        server = self.server = viser.ViserServer(host=self.config.host, port=self.config.port, label="Elastic Strips")
        server.scene.set_up_direction("+z")
        self._camera()
        preparing = server.gui.add_html(preparing_html(scene.name))
        log.info("preparing %s on %s", scene.name, self.url)
        try:
            setup = build_setup(scene)
        except BaseException:
            server.stop()  # a plan that does not fit its robot: nothing keeps serving
            self.server = None
            raise
        preparing.remove()
        inbox = self.inbox = Inbox(scene.obstacles, scene.params, animate=self.config.animate)
        loop = self.loop = StripLoop(inbox, setup, max_rate_hz=self.config.max_rate_hz)
        display = Display(light_geometry=self.config.light_geometry)

        def latest() -> LoopSnapshot:
            return loop.latest

        # Callbacks are handed out here, once: widgets and gizmos -> the panel's callbacks -> the Inbox.
        panel = self.panel = Panel(server, inbox, latest, self._display_changed, display)
        # The publisher shows the feed: the loop's snapshots, or a replay's (app/replay.py), whose
        # gizmos refuse drags; the replay panel opens and plays replays.
        feed = self.feed = Feed(loop)
        feed.set_live_drag(panel.on_drag)
        view = self.view = SceneView(server, on_drag=feed.on_drag, on_click=panel.select, controls=feed.controls)
        self.replay_panel = ReplayPanel(server, feed, panel)
        publisher = self.publisher = Publisher(
            server,
            feed,
            view,
            panel,
            rate_hz=self.config.display_hz,
            replay_panel=self.replay_panel,
            on_new_scene=self._reframe,
        )
        self.watchdog = StalledClientWatchdog(server, self.config.stall_timeout_s).start()
        self.memory = MemoryKeeper(call=self._on_event_loop).start()
        if replay is not None:
            feed.open(replay, Path(self.config.replay or "").name)  # pauses the loop until "back to live"
        loop.start()
        publisher.start()
        log.info("serving %s on %s", scene.name, self.url)
        return self

    def _replay(self) -> ResultReplay | None:
        """The result file to show first (``config.replay``), read and checked before anything
        listens (EstripError for a bad one); None without one."""
        if self.config.replay is None:
            return None
        scene = load_scene(self.config.scene) if self.config.scene is not None else None
        return ResultReplay(load_result(self.config.replay, scene=scene))

    def _on_event_loop(self, fn: Callable[[], object]) -> None:
        """Run ``fn`` on viser's event loop thread (its private loop: see app/watchdog.py)."""
        loop = None if self.server is None else self.server._websock_server._background_event_loop
        if loop is None:
            raise RuntimeError("viser's event loop is not running")
        loop.call_soon_threadsafe(fn)  # RuntimeError once it has closed

    def _display_changed(self, display: Display) -> None:
        if self.publisher is not None:
            self.publisher.display_changed(display)

    def _camera(self) -> None:
        """Each browser that connects gets the current scene's view (app/camera.py)."""
        server = self.server
        assert server is not None

        @server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            _place_camera(client, self._framing)

    def _reframe(self, snap: LoopSnapshot) -> None:
        """A new scene or robot is shown: frame it, for later browsers and for those open now
        (their cameras are written on viser's event loop, where their own camera messages are
        applied, so that a position and its look-at go out together)."""
        self._framing = framing(snap.scene, snap.robot)
        if self.view is not None:  # gizmos to the scene's size (redrawn with the new setup)
            self.view.gizmo_floor = gizmo_floor(self._framing)
        server = self.server
        if server is None:
            return
        for client in list(server.get_clients().values()):
            try:
                self._on_event_loop(functools.partial(_place_camera, client, self._framing))
            except RuntimeError:
                return  # the server is stopping

    def wait_ready(self, timeout: float = 10.0) -> bool:
        """Block until the loop has produced a state and the publisher drawn it (tests, main)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.publisher is not None and self.publisher.last_published is not None:
                if self.publisher.last_published.state is not None:
                    return True
            time.sleep(0.01)
        return False

    def stop(self) -> None:
        """Stop the publisher, the loop and the server (well within 2 s)."""
        if self.publisher is not None:
            self.publisher.stop()
        if self.feed is not None:
            self.feed.stop()
        if self.loop is not None:
            self.loop.stop()
        if self.watchdog is not None:
            self.watchdog.stop()
        if self.memory is not None:
            self.memory.stop()
        if self.server is not None:
            abort_all(self.server)  # a client that does not read would hold up the close handshake
            self.server.stop()
