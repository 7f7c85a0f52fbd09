"""The 3D scene: nodes created once, then updated in place from loop snapshots.

What is drawn (paper Fig. 7): the robot at its current configuration, a few translucent ghost
robots along the strip, the strip itself as line segments joining each joint frame across
consecutive configurations, the protective hulls' bubbles as one batched translucent sphere
mesh, and the obstacles under transform gizmos: primitives and meshes as solid surfaces (a mesh
its own triangles), point clouds as points (at most ``MAX_DRAWN_POINTS`` of them). Consecutive
hulls are coloured by connectedness: green connected, red not.

Only the publisher thread creates, removes and updates these nodes, with one exception: a
gizmo's pose is written on viser's event loop, where viser applies the clients' pose messages
to it and the drag handler reads them (see ``SceneView._write_gizmo``). The drag and click
handlers are given once, at construction; they write to the Inbox only (a refused pose is a
restore request there, which the publisher carries out from the next snapshot's controls).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import trimesh
import viser

from estrip_core import Obstacle, Robot, StripState

from .geometry import (
    BodyMesh,
    drawn_points,
    gizmo_pose,
    obstacle_mesh,
    obstacle_pose,
    placements,
    robot_meshes,
    shape_pivot,
)

log = logging.getLogger("estrip.app")

GREEN = np.array([40, 170, 70], np.uint8)
RED = np.array([225, 45, 45], np.uint8)
GHOSTS = 4
OBSTACLE_COLOR = (230, 150, 40)
SELECTED_COLOR = (250, 210, 60)


@dataclass(frozen=True)
class Display:
    """What the user chose to see."""

    bubbles: bool = True
    lines: bool = True
    ghosts: bool = True
    robot: bool = True
    light_geometry: bool = False
    all_bubbles: bool = False
    """Draw every configuration's free-space bubbles too (capped at d0), not only those near an
    obstacle and those of the drawn robot and ghosts: hundreds of overlapping translucent spheres,
    which took software WebGL from ~20 to ~2 frames per second."""


def hull_pair_colors(connected: np.ndarray) -> np.ndarray:
    """Colour of each pair of consecutive hulls: (n-1, 3) uint8, green connected, red not."""
    return np.where(np.asarray(connected, bool)[:, None], GREEN, RED).astype(np.uint8)


def strip_segments(joint_positions: np.ndarray, connected: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The strip's lines: each joint frame joined across consecutive configurations.

    Args:
        joint_positions: (n, J, 3) [m].
        connected: (n-1,) bool.

    Returns:
        points (N, 2, 3) float32 and colours (N, 2, 3) uint8, N = (n-1) J.
    """
    jp = np.asarray(joint_positions, np.float32)
    n, J = jp.shape[:2]
    if n < 2:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    points = np.stack([jp[:-1], jp[1:]], axis=2).reshape(-1, 2, 3)
    colors = np.repeat(hull_pair_colors(connected)[:, None, None, :], J, axis=1)
    colors = np.broadcast_to(colors, (n - 1, J, 2, 3)).reshape(-1, 2, 3)
    return points, np.ascontiguousarray(colors)


def bubble_instances(
    state: StripState, cap: float, free: bool = False, shown: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The bubbles as sphere instances: centres (B, 3), radii (B,) capped at ``cap`` [m] for
    display (free space is unbounded without obstacles), colours (B, 3): red when a hull pair
    the bubble's configuration belongs to is not connected, and opacity multipliers (B,):
    faint where the bubble is capped (nothing within ``cap``), strong where an obstacle is near.

    Drawn: every bubble with an obstacle within ``cap``, and every bubble of the configurations
    ``shown`` (indices, those drawn as robot and ghosts); all bubbles when ``free``."""
    b = state.bubbles
    raw = np.asarray(b.radius, float)
    config = np.asarray(b.config, int)
    ok = np.ones(state.n_configs, bool)
    bad = ~np.asarray(state.connected, bool)
    ok[:-1] &= ~bad
    ok[1:] &= ~bad
    keep = np.ones(len(raw), bool) if free else raw < cap
    if shown is not None and not free:
        keep |= np.isin(config, shown)
    colors = np.where(ok[config[keep]][:, None], GREEN, RED).astype(np.uint8)
    opacity = np.where(raw[keep] < cap, 1.0, 0.2).astype(np.float32)
    radius = np.minimum(raw[keep], cap).astype(np.float32)
    return np.asarray(b.centre, np.float32)[keep], radius, colors, opacity


def ghost_indices(n: int, k: int = GHOSTS) -> np.ndarray:
    """Indices of ``k`` configurations spread inside a strip of ``n`` (ends excluded when possible)."""
    if n <= 2:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, k + 2).round().astype(int)[1:-1])


#: Called with a pose a client sent for an obstacle's gizmo: (obstacle name, position (3,) [m] and
#: wxyz (4,) as sent, unchecked, the client or None). Runs on viser's event loop, in message order,
#: within the handling of that message (nothing else writes the gizmo in between).
DragHandler = Callable[[str, np.ndarray, np.ndarray, "viser.ClientHandle | None"], None]

#: Called with an obstacle's name when a client clicks its shape (viser's thread pool).
ClickHandler = Callable[[str], None]

#: An obstacle's shape node: a mesh (primitives and meshes) or a point cloud.
ShapeHandle = viser.MeshHandle | viser.PointCloudHandle


class PlacedObstacles(Protocol):
    """What the view reads of the controls (the live :class:`~estrip_app.inbox.Controls` or a
    replay's): the obstacles as placed and, per name, how many poses sent for it were refused."""

    @property
    def obstacles(self) -> tuple[Obstacle, ...]: ...

    @property
    def restores(self) -> Mapping[str, int]: ...


class SceneView:
    """Owns the scene nodes of one viser server; only the publisher thread calls it after construction
    (a gizmo's pose is then written on viser's event loop: ``_write_gizmo``).

    Args:
        server: the viser server.
        on_drag: given every gizmo's pose updates (registered once per gizmo, when it is created).
        on_click: given clicks on obstacle shapes.
        controls: the controls as they are now (the Inbox's of what runs, live or a replay),
            read on viser's event loop just before a gizmo is written (``_write_gizmo``).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        on_drag: DragHandler,
        on_click: ClickHandler,
        controls: Callable[[], PlacedObstacles],
    ):
        self.server = server
        self._on_drag, self._on_click, self._controls = on_drag, on_click, controls
        #: The smallest gizmo [m] (:func:`gizmo_scale`); the server sets it per scene (app/camera.py).
        self.gizmo_floor = GIZMO_FLOOR
        scene = server.scene
        scene.add_grid("/grid", width=8, height=6, cell_size=0.5, position=(1.5, 0.0, 0.0))
        sphere = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
        self._sphere = (np.asarray(sphere.vertices, np.float32), np.asarray(sphere.faces, np.uint32))
        self.lines = scene.add_line_segments(
            "/strip/lines", np.zeros((1, 2, 3), np.float32), (40, 170, 70), thickness=0.018
        )
        self.bubbles = scene.add_batched_meshes_simple(
            "/strip/bubbles",
            *self._sphere,
            batched_wxyzs=np.array([[1.0, 0, 0, 0]], np.float32),
            batched_positions=np.zeros((1, 3), np.float32),
            batched_scales=np.zeros(1, np.float32),
            opacity=0.3,
            cast_shadow=False,
            receive_shadow=False,
            lod="off",
        )
        self._n_bubbles = 1
        self.robot_nodes: list[tuple[BodyMesh, viser.MeshHandle]] = []
        self.ghost_nodes: list[tuple[BodyMesh, viser.BatchedMeshHandle]] = []
        self._robot: Robot | None = None
        self._light: bool | None = None  # whether the robot node shows the collision geometry
        self._shown: Any = None  # the GeometryModel the robot node shows (pin)
        self._data: tuple[Any, Any, Any] | None = None  # pin Data, GeometryData of _shown and of the collision model
        self.obstacles: dict[str, tuple[Obstacle, viser.TransformControlsHandle, ShapeHandle]] = {}
        self._painted: dict[str, tuple[int, int, int]] = {}  # obstacle name -> its shape's colour as last set
        self.selected: str | None = None
        self._restores: dict[str, int] = {}  # controls.restores as last acted on
        self._written: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # gizmo poses as last set from here
        self._broken: set[str] = set()  # gizmos whose pose setters failed (event loop): recreated next frame

    def _write_gizmo(
        self,
        name: str,
        ctl: viser.TransformControlsHandle,
        target: tuple[np.ndarray, np.ndarray],
        placed: Obstacle | None,
        restores: int,
    ) -> None:
        """Set the gizmo of ``name`` to ``target`` (position (3,) [m], wxyz (4,)) on viser's event
        loop, if that is still the latest word on it.

        Why on the loop: viser writes a gizmo's handle there from each pose message (orientation,
        then position) and the drag handler reads it there. Written from the publisher's thread,
        the two writes could land between those, and a refused position with the restored
        orientation is a valid pose, which the handler committed (a drag with a zero quaternion
        moved the ball to its position, under load). On the loop, each message is applied and
        decided on as one step, and this write runs between messages, after the relay of a
        refused pose to the other browsers (so it overrides it everywhere).

        Why the check: ``target`` was decided from a snapshot (``placed``: the obstacle as placed
        there, ``restores``: its refusal count there). If, by the time the write runs, a drag has
        been accepted (the obstacle is placed elsewhere) or refused again (another count: that
        refusal's own put-back follows), writing it would undo a newer word, so it is dropped
        (a scripted gizmo is written again next frame, where its pose differs from this one).
        A handle whose setters fail on what a client left in it is recreated next frame.
        """

        def write() -> None:
            now = self._controls()
            if ctl._impl.removed or now.restores.get(name, 0) != restores:
                return
            if not _same_placement(next((o for o in now.obstacles if o.name == name), None), placed):
                return
            try:
                ctl.position, ctl.wxyz = target
            except Exception:  # noqa: BLE001 - a gizmo a client left in a bad state: recreate it
                log.warning("recreating the gizmo of %s", name, exc_info=True)
                self._broken.add(name)

        self.server.get_event_loop().call_soon_threadsafe(write)

    # -- robot -----------------------------------------------------------------------------
    def set_robot(self, robot: Robot, light_geometry: bool) -> None:
        """(Re)create the robot and ghost nodes when the robot or the geometry choice changes.

        The visual geometry is only touched when it is shown: a robot's visual meshes are read on
        first use (``Robot.visual_model``), which is slow (the Panda's 134k triangles), and this
        runs on the display thread.
        """
        if robot is self._robot and light_geometry == self._light:
            return
        for _, h in self.robot_nodes + self.ghost_nodes:
            h.remove()
        scene = self.server.scene
        shown = robot.collision_model if light_geometry else robot.visual_model
        self.robot_nodes = [
            (m, scene.add_mesh_simple(f"/robot/{m.index}", m.vertices, m.faces, color=m.color, flat_shading=False))
            for m in robot_meshes(shown)
        ]
        one = np.zeros((1, 3), np.float32)
        self.ghost_nodes = [
            (
                m,
                scene.add_batched_meshes_simple(
                    f"/ghosts/{m.index}",
                    m.vertices,
                    m.faces,
                    batched_wxyzs=np.array([[1.0, 0, 0, 0]], np.float32),
                    batched_positions=one,
                    batched_colors=(120, 160, 230),
                    opacity=0.25,
                    cast_shadow=False,
                    receive_shadow=False,
                    lod="off",
                ),
            )
            for m in robot_meshes(robot.collision_model)
        ]
        self._robot, self._light, self._shown = robot, light_geometry, shown
        self._data = (robot.model.createData(), shown.createData(), robot.collision_model.createData())

    def _place_robot(self, q: np.ndarray, show: bool) -> None:
        robot = self._robot
        assert robot is not None and self._data is not None
        pos, wxyz = placements(robot.model, self._shown, q[None], self._data[0], self._data[1])
        for m, h in self.robot_nodes:
            h.visible = show
            if show:
                h.position = pos[0, m.index]
                h.wxyz = wxyz[0, m.index]

    def _place_ghosts(self, Q: np.ndarray, show: bool) -> None:
        robot = self._robot
        assert robot is not None and self._data is not None
        if not show or len(Q) == 0:
            for _, h in self.ghost_nodes:
                h.visible = False
            return
        pos, wxyz = placements(robot.model, robot.collision_model, Q, self._data[0], self._data[2])
        for m, h in self.ghost_nodes:
            h.visible = True
            set_props(h, batched_positions=pos[:, m.index], batched_wxyzs=wxyz[:, m.index])

    # -- obstacles -------------------------------------------------------------------------
    def sync_obstacles(self, shown: tuple[Obstacle, ...], controls: PlacedObstacles, rebuild: bool = False) -> None:
        """Create gizmos for new obstacles, remove gone ones, move scripted ones, put refused ones back.

        Args:
            shown: the obstacles as the loop's update saw them (scripted ones where their script
                has them): what is drawn.
            controls: the controls that update was computed from: the obstacles as placed, whether
                scripted motion plays, and the refused poses (``restores``).
            rebuild: recreate every gizmo (a new scene was loaded: poses come from the file).

        A gizmo is only moved from here while its obstacle follows a script (playing, or paused
        and held where the update saw it: the gizmo, the drawn shape and the certified world
        agree, so a drag that starts without moving changes nothing), or to undo a refused pose;
        otherwise the gizmo *is* the obstacle's pose and writing it back would fight the user.
        Such a move is written on viser's event loop, and dropped there if a newer drag was
        accepted or refused meanwhile (``_write_gizmo``). A gizmo put back or recreated takes
        the pose of ``controls.obstacles`` (a scripted one: the pose shown): the refusal and that
        pose are one Inbox value, so the pose is never older than the refusal (the next drag
        then starts from where the obstacle really is).
        """
        placed = {o.name: o for o in controls.obstacles}
        refused = {n for n, k in controls.restores.items() if self._restores.get(n, 0) != k}
        self._restores = dict(controls.restores)
        names = {o.name for o in shown} if not rebuild else set()
        for name in [n for n in self.obstacles if n not in names]:
            _, ctl, _ = self.obstacles.pop(name)
            self._painted.pop(name, None)
            self._written.pop(name, None)
            _remove(ctl)
        for o in shown:
            # A scripted obstacle is drawn where its script has it, playing or paused (held
            # where the loop's update saw it when paused, not at its placed pose): its gizmo
            # follows that pose whenever it changed since it was last written there.
            scripted = o.motion is not None
            latest = placed.get(o.name)
            pose = o if scripted or latest is None or not _same_shape(latest, o) else latest
            entry = self.obstacles.get(o.name)
            if entry is not None and _same_shape(entry[0], o) and o.name not in self._broken:
                _, ctl, mesh = entry
                if o.name not in refused or _holds_pose(ctl):
                    target = gizmo_pose(pose)
                    if o.name in refused or (scripted and not _same_pose(self._written.get(o.name), target)):
                        self._write_gizmo(o.name, ctl, target, latest, controls.restores.get(o.name, 0))
                        self._written[o.name] = target
                    self.obstacles[o.name] = (o, ctl, mesh)
                    continue
                # else: viser stored the refused pose as sent (another shape or type): its pose
                # setters fail on it, so the gizmo is recreated.
            if entry is not None:
                _remove(entry[1])
            self._broken.discard(o.name)
            self._painted.pop(o.name, None)
            self.obstacles[o.name] = self._add_obstacle(pose)
            self._written[o.name] = gizmo_pose(pose)
        for name, (_, _, shape) in self.obstacles.items():
            color = SELECTED_COLOR if name == self.selected else OBSTACLE_COLOR
            if self._painted.get(name) != color:
                _paint(shape, color)
                self._painted[name] = color

    def _add_obstacle(self, o: Obstacle) -> tuple[Obstacle, viser.TransformControlsHandle, ShapeHandle]:
        """The gizmo at the obstacle's pivot (:func:`~estrip_app.geometry.shape_pivot`), its shape
        under it in the obstacle's frame, and their callbacks."""
        scene = self.server.scene
        position, wxyz = gizmo_pose(o)
        scale = gizmo_scale(o, self.gizmo_floor)
        ctl = scene.add_transform_controls(f"/obstacles/{o.name}", scale=scale, position=position, wxyz=wxyz)
        pivot = shape_pivot(o)
        offset = -pivot  # the shape's frame (the obstacle's) seen from the gizmo's
        shape: ShapeHandle
        if o.shape == "points":
            assert o.geometry is not None  # an Obstacle's invariant
            shape = scene.add_point_cloud(
                f"/obstacles/{o.name}/shape",
                drawn_points(o.geometry.vertices),
                colors=OBSTACLE_COLOR,
                point_size=2 * o.radius,  # the points' diameter [m]
                point_shape="circle",
                precision="float32",
                position=offset,
            )
        else:
            vertices, faces = obstacle_mesh(o)
            shape = scene.add_mesh_simple(
                f"/obstacles/{o.name}/shape",
                vertices,
                faces,
                color=OBSTACLE_COLOR,
                flat_shading=o.shape == "mesh",  # furniture has edges (trimesh shares a box's corners)
                position=offset,
            )
        self._painted[o.name] = OBSTACLE_COLOR
        name, on_drag, on_click = o.name, self._on_drag, self._on_click

        # async: viser then runs a gizmo's callbacks in message order on its event loop (a
        # thread-pool callback could commit an older pose after a newer one). The pose read
        # here is the one this message carried (gizmos are written on the loop only: see
        # _write_gizmo), and the handler decides on it within this message's handling, so a
        # put-back queued meanwhile sees that decision. The drag's end (phase "end") commits
        # the pose again.
        @ctl.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            pose = obstacle_pose(pivot, np.array(event.target.position), np.array(event.target.wxyz))
            on_drag(name, *pose, event.client)

        if isinstance(shape, viser.MeshHandle):  # viser's point clouds take no clicks: pick it in 'selected'

            @shape.on_click
            def _(event: viser.SceneNodePointerEvent) -> None:
                on_click(name)

        return o, ctl, shape

    # -- every frame -----------------------------------------------------------------------
    def update(self, state: StripState | None, display: Display, d0: float) -> None:
        """Draw ``state``. Call inside ``server.atomic()``."""
        if state is None or self._robot is None:
            return
        Q = np.asarray(state.configurations)
        self._place_robot(Q[0], display.robot)
        ghosts = ghost_indices(len(Q))
        self._place_ghosts(Q[ghosts], display.ghosts)
        points, colors = strip_segments(state.joint_positions, state.connected)
        self.lines.visible = display.lines and len(points) > 0
        if display.lines and len(points) > 0:
            set_props(self.lines, points=points, colors=colors)
        centres, radii, bubble_colors, bubble_opacity = bubble_instances(
            state, cap=d0, free=display.all_bubbles, shown=np.concatenate([[0], ghosts])
        )
        self.bubbles.visible = display.bubbles and len(centres) > 0
        if display.bubbles and len(centres) > 0:
            # A fixed instance capacity (the next power of two), unused instances scaled to zero:
            # insertions and removals then do not resize the browser's instance buffers.
            n = len(centres)
            capacity = max(self._n_bubbles, 1 << (n - 1).bit_length())
            pad = capacity - n
            self._n_bubbles = capacity
            set_props(  # every per-instance array in one message: a new count never meets old arrays
                self.bubbles,
                batched_wxyzs=np.tile(np.array([[1.0, 0, 0, 0]], np.float32), (capacity, 1)),
                batched_positions=np.concatenate([centres, np.zeros((pad, 3), np.float32)]),
                batched_scales=np.concatenate([radii, np.zeros(pad, np.float32)]),
                batched_colors=np.concatenate([bubble_colors, np.zeros((pad, 3), np.uint8)]),
                batched_opacities=np.concatenate([bubble_opacity, np.zeros(pad, np.float32)]),
            )


def set_props(handle: viser.SceneNodeHandle, **props: np.ndarray) -> None:
    """Assign several array props of a scene node in one wire message.

    viser sends one ``SceneNodeUpdateMessage`` per assignment, and every client's stream
    serialises each message separately, so per-frame cost grows with messages x clients. The
    message's ``updates`` is a dict: this stores each changed array in the handle's server-side
    props (which new clients are replayed from) as an assignment would, then queues one message
    with all of them. Uses viser internals (``_impl``, ``_queue_scene_message``), pinned with
    viser 1.1.x; tests/app/test_server.py checks that clients receive the values.
    """
    impl = handle._impl
    updates: dict[str, np.ndarray] = {}
    for name, value in props.items():
        current = getattr(impl.props, name)
        value = np.asarray(value)
        if isinstance(current, np.ndarray):
            value = value.astype(current.dtype, copy=False)  # keep the dtype the client was sent
            if value.shape == current.shape and np.array_equal(value, current):
                continue
        setattr(impl.props, name, value.copy())
        updates[name] = value.copy()  # the wire's own copy (the stored one may change in place)
    if updates:
        impl.api._queue_scene_message(viser._messages.SceneNodeUpdateMessage(impl.name, updates))


#: The smallest gizmo [m] in the mobile manipulator's scenes (a small arm's scene takes less).
GIZMO_FLOOR = 0.5


def gizmo_scale(o: Obstacle, floor: float = GIZMO_FLOOR) -> float:
    """Size of an obstacle's gizmo [m]: 2.5 times a primitive's half size, 1.25 times a mesh's or
    a cloud's (a shelf's gizmo as wide as the shelf hid a small arm), at least ``floor``; a
    mesh's or a cloud's at most 1.5 (a room-sized cloud's gizmo would hide the scene)."""
    if o.geometry is not None:
        v = np.asarray(o.geometry.vertices, float)
        return float(np.clip(1.25 * np.max(v.max(axis=0) - v.min(axis=0)) / 2, floor, max(floor, 1.5)))
    size = o.radius if o.shape != "box" else float(np.max(o.size)) / 2
    return max(floor, 2.5 * size)


def _paint(shape: ShapeHandle, color: tuple[int, int, int]) -> None:
    if isinstance(shape, viser.PointCloudHandle):
        shape.colors = color  # type: ignore[assignment]  # viser casts an RGB tuple
    else:
        shape.color = color


def _remove(handle: viser.SceneNodeHandle) -> None:
    try:
        handle.remove()
    except Exception:  # noqa: BLE001 - already gone with its client state
        log.debug("removing a scene node failed", exc_info=True)


def _holds_pose(ctl: viser.TransformControlsHandle) -> bool:
    """Whether the gizmo's stored pose is float (3,) and (4,): its setters can overwrite it in place."""
    p, q = np.asarray(ctl.position), np.asarray(ctl.wxyz)
    return p.shape == (3,) and q.shape == (4,) and p.dtype.kind == "f" and q.dtype.kind == "f"


def _same_pose(a: tuple[np.ndarray, np.ndarray] | None, b: tuple[np.ndarray, np.ndarray]) -> bool:
    """Whether gizmo poses ``a`` (None: never written) and ``b`` ((3,) [m], wxyz (4,)) are the same."""
    return a is not None and np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def _same_placement(a: Obstacle | None, b: Obstacle | None) -> bool:
    """Whether ``a`` and ``b`` (None: not placed) are placed alike: the same pose, both scripted or neither."""
    if a is None or b is None:
        return a is b
    return (
        np.array_equal(a.position, b.position)
        and np.array_equal(a.wxyz, b.wxyz)
        and (a.motion is None) == (b.motion is None)
    )


def _same_shape(a: Obstacle, b: Obstacle) -> bool:
    """Whether ``a`` and ``b`` are drawn the same (a mesh or a cloud: the same geometry object)."""
    return (
        a.shape == b.shape
        and a.radius == b.radius
        and a.length == b.length
        and np.array_equal(a.size, b.size)
        and a.geometry is b.geometry
    )
