"""The GUI panel: gains, scene and robot choice, obstacles, display options and the status area.

Widgets are created once per server and shared by every browser. Their callbacks (and the
gizmos' drag callback, :meth:`Panel.on_drag`) run on viser's threads; they validate what a
client sent, then replace whole values in the Inbox (or ask the loop for a new setup). A
rejected value is put back and the sender told why; a rejected pose becomes a restore request
in the Inbox, which the publisher carries out. The methods under "from the publisher" run on
the publisher thread and read only the snapshot they are given, never the Inbox.
"""

from __future__ import annotations

import html
import json
import logging
import math
import re
import reprlib
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from enum import Enum
from typing import Any, Literal

import numpy as np
import viser

from estrip_core import (
    TASK_MODES,
    EstripError,
    ParameterError,
    PlannerStatus,
    RobotSpec,
    Scene,
    SceneError,
    Status,
    StripParams,
    load_scene,
    robot_names,
    shipped_scenes,
)

from .drawing import Display
from .inbox import Controls, Inbox
from .setups import build_setup, new_obstacle, robot_label, scene_for_robot, shipped_meshes
from .snapshot import LoopSnapshot

log = logging.getLogger("estrip.app")

#: Gain sliders: parameter name -> (label, min, max, step). Only fields StripParams has are shown.
GAIN_SLIDERS: dict[str, tuple[str, float, float, float]] = {
    "k_c": ("k_c contraction", 0.0, 10.0, 0.05),
    "k_r": ("k_r repulsion", 0.0, 10.0, 0.05),
    "d0": ("d0 influence [m]", 0.05, 1.0, 0.01),
    "k_posture": ("posture gain", 0.0, 1.0, 0.01),
    "k_tension": ("tension gain", 0.0, 10.0, 0.1),
    "step": ("step size h", 0.5, 50.0, 0.5),
}


class AppStatus(str, Enum):
    """What the badge says when there is no strip state to report (the app's own words)."""

    PREPARING = "preparing"
    """The first strip is being built: on a fresh install its kernels compile (seconds)."""
    STARTING = "starting"
    """No update of this setup yet."""
    ERROR = "error"
    """The latest update failed (the strip was reset); the error is recent."""
    LOOP_STOPPED = "loop_stopped"
    """The loop thread is gone: nothing shown is current."""


#: Badge colour of each status the panel shows (a status not listed is grey).
STATUS_COLORS: dict[Status | AppStatus, str] = {
    Status.VALID: "#2b8a3e",
    Status.INVALID: "#c92a2a",
    Status.REPLANNING: "#e8590c",
    Status.TASK_SUSPENDED: "#d9a400",
    AppStatus.ERROR: "#c92a2a",
    AppStatus.LOOP_STOPPED: "#212529",
}

_SHORT = reprlib.Repr()
_SHORT.maxstring = _SHORT.maxother = 60
_SHORT.maxlist = _SHORT.maxdict = _SHORT.maxtuple = 4
_SHORT.maxlevel = 2


def quoted(value: object) -> str:
    """``repr(value)`` shortened to one short line: for notifications that quote what a client sent."""
    return _SHORT.repr(value)


#: Colours of the notifications the panel sends (a refusal, a hint).
NoticeColor = Literal["red", "yellow"]

#: Seconds an error stays in the status area.
ERROR_SECONDS = 20.0

#: Seconds of history in the live plot.
PLOT_SECONDS = 20.0

#: Seconds a widget may show a value the app never took before it is put back (see ``reconcile``).
STALE_SECONDS = 1.0


def status_html(snap: LoopSnapshot, loop_alive: bool = True) -> str:
    """The coloured status badge a person reads at a glance."""
    state = snap.state
    status: Status | AppStatus
    if not loop_alive:
        status = AppStatus.LOOP_STOPPED
    elif state is None:
        status = AppStatus.ERROR if snap.error and snap.error_seq and _recent(snap) else AppStatus.STARTING
    else:
        status = state.status
    color = STATUS_COLORS.get(status, "#868e96")
    extra = ""
    if state is not None and state.held:
        extra = " · holding last certified strip"
    if snap.building:
        extra += f" · loading {snap.building}…"
    if state is not None and state.planner == PlannerStatus.PLANNING:
        extra += " · planning a new path"
    if snap.at_goal:
        extra += " · at the goal"
    elif snap.executing:
        extra += " · executing"
    return _badge(status, color, extra)


def preparing_html(scene_name: str) -> str:
    """The badge a browser sees while the app builds its first strip (before the panel exists):
    on a fresh install the strip's kernels compile first, which takes seconds."""
    return _badge(AppStatus.PREPARING, "#1c7ed6", f" · {scene_name}: compiling the strip's kernels (first start only)…")


def _badge(status: Status | AppStatus, color: str, extra: str) -> str:
    label = status.value.replace("_", " ").upper()
    return (
        f'<div style="padding:6px 10px;border-radius:6px;background:{color};color:white;'
        f'font-weight:600;font-family:sans-serif" data-status="{status.value}">{label}'
        f'<span style="font-weight:400">{html.escape(extra)}</span></div>'
    )


def _recent(snap: LoopSnapshot) -> bool:
    return time.monotonic() - snap.error_time < ERROR_SECONDS


def metrics_markdown(snap: LoopSnapshot, display_hz: float, insertions: int, removals: int) -> str:
    """The numbers under the badge."""
    state = snap.state
    if state is None:
        body = "waiting for the first update"
    else:
        c = state.min_clearance
        clearance = "∞ (no obstacle)" if not math.isfinite(c) else f"{c * 100:.1f} cm"
        # Short lines, the replanning and route lines always there: the panel keeps its height
        # (a line that wrapped or appeared moved the sliders below under the pointer).
        body = (
            f"**loop** {snap.loop_hz:,.0f} Hz · **display** {display_hz:.0f} Hz  \n"
            f"**update** {state.update_ms:.2f} ms · **configurations** {state.n_configs}  \n"
            f"**min clearance** {clearance}  \n"
            f"**insertions / removals** {insertions} / {removals}"
        )
        if state.task_error is not None:
            mode = snap.scene.task.mode
            body += f"  \n**task** {mode}: error {state.task_error * 1e3:.2f} mm"
            if state.task_error_rot is not None:
                body += f", {state.task_error_rot * 1e3:.2f} mrad"
            if state.status == Status.TASK_SUSPENDED:
                body += f" (suspended on {int(np.count_nonzero(state.task_suspended))} configurations)"
        body += f"  \n**replans** {state.replans} · planner {state.planner.value}"
        # Where the followed route came from, and the switches to cheaper ones (never a jump of the robot).
        body += f"  \n**route** {state.route.value} · **switches** {state.switches}"
    if snap.error and _recent(snap):
        body += f"  \n⚠ {snap.error}"
    return f"**{snap.scene.robot}** · {snap.scene.name}  \n{body}"


class Panel:
    """The GUI of one server.

    Args:
        server: the viser server.
        inbox: where accepted values go.
        latest: returns the loop's newest snapshot (for the scene and robot being run).
        on_display: called with the new :class:`Display` when a display checkbox changes.
        display: what is shown at start.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        inbox: Inbox,
        latest: Callable[[], LoopSnapshot],
        on_display: Callable[[Display], None],
        display: Display,
    ):
        self.server, self.inbox, self.latest = server, inbox, latest
        self._on_display = on_display
        self.display = display
        self._lock = threading.RLock()  # sync_to assigns values whose callbacks take it too
        self._history: deque[tuple[float, float, float]] = deque(maxlen=400)
        # The end-effector task frame each (scene, robot) named, for a switch back to
        # end_effector after another mode (which takes no frame: TaskSpec).
        self._task_frames: dict[tuple[str, str], str | None] = {}
        gui = server.gui
        gui.configure_theme(control_width="medium")
        snap = latest()
        self.folders: dict[str, viser.GuiFolderHandle] = {}  # by label (show_live hides the live ones)

        with self._folder("Status"):
            self.status = gui.add_html(status_html(snap))
            self.metrics = gui.add_markdown(metrics_markdown(snap, 0.0, 0, 0))
            self.plot = gui.add_uplot(
                data=(np.zeros(2), np.zeros(2), np.zeros(2)),
                series=(
                    {"label": "t [s]"},
                    {"label": "min clearance [m]", "stroke": "#2b8a3e", "width": 2, "scale": "m"},
                    {"label": "loop [Hz]", "stroke": "#1c7ed6", "width": 2, "scale": "hz"},
                ),
                scales={"x": {"time": False}, "m": {"auto": True}, "hz": {"auto": True}},
                axes=({}, {"scale": "m", "label": "m"}, {"scale": "hz", "side": 1, "label": "Hz"}),
                aspect=2.0,
            )

        with self._folder("Gains"):
            self.sliders: dict[str, viser.GuiSliderHandle] = {}
            for name, (label, lo, hi, step) in GAIN_SLIDERS.items():
                if name not in StripParams.names():
                    continue
                value = float(np.clip(getattr(snap.params, name), lo, hi))
                h = gui.add_slider(label, min=lo, max=hi, step=step, initial_value=value)
                h.on_update(self._param_callback(name, lo, hi))
                self.sliders[name] = h
            self._accepted: dict[str, float] = {n: float(h.value) for n, h in self.sliders.items()}
            # Controls.version at which each slider's value was taken: a snapshot older than that
            # must not put it back (sync_to).
            self._accepted_version: dict[str, int] = dict.fromkeys(self.sliders, 0)

        with self._folder("Scene"):
            presets = list(shipped_scenes())
            # The scene running is what the dropdown shows: a scene file the app was started with
            # (--scene) is listed first under its name (choosing it again changes nothing; it is
            # not a preset a client can load), never another scene's name in its place.
            initial_preset = snap.scene.name
            options = presets if initial_preset in presets else [initial_preset, *presets]
            self.preset = gui.add_dropdown("preset", options=options, initial_value=initial_preset)
            self._preset = initial_preset  # the preset shown as chosen (a refused name is put back to it)
            self.preset.on_update(self._on_preset)
            # File robots this app has run (--robot, a scene's or a preset's robot mapping), by their
            # label in the dropdown: a client picks a label, never a path.
            self._file_robots: dict[str, RobotSpec] = {}
            choice = self._robot_choice(snap.scene.robot)
            self.robot = gui.add_dropdown("robot", options=self._robot_options(), initial_value=choice)
            self.robot.on_update(self._on_robot)
            mode = snap.scene.task.mode
            self.task_mode = gui.add_dropdown(
                "task mode",
                options=list(TASK_MODES),
                initial_value=mode if mode in TASK_MODES else TASK_MODES[0],
            )
            self.task_mode.on_update(self._on_task_mode)
            self.locked = gui.add_text(
                "locked joints",
                initial_value=locked_text(snap.scene),
                hint="Joints held at their planned values, comma-separated (the plan must keep them "
                "still; still gripper fingers are held anyway). A change restarts the strip from the plan.",
            )
            self.locked.on_update(self._on_locked)
            self.animate = gui.add_checkbox("animate obstacles", initial_value=inbox.snapshot().animate)
            self.animate.on_update(lambda e: self.inbox.set_animate(bool(e.target.value)))
            self.play = gui.add_button("play execution", hint="Move the robot along the strip (pause to stop).")
            self.play.on_click(self._on_play)
            self.reset = gui.add_button("reset strip", hint="Back to the planned path, sampled again.")
            self.reset.on_click(lambda e: self.inbox.request_reset())
            self.replan = gui.add_button(
                "replan", hint="Plan a new path to the goal around the obstacles now (RRT-Connect)."
            )
            self.replan.on_click(lambda e: self.inbox.request_replan())
            self.save = gui.add_button(
                "save scene", hint="Download the scene as placed (estrip run and --scene take it)."
            )
            self.save.on_click(self._on_save)

        with self._folder("Obstacles"):
            controls = inbox.snapshot()
            self._options_world = controls.world_version  # Controls.world_version of the options shown
            self.selected = gui.add_dropdown("selected", options=_obstacle_options(controls), initial_value="(none)")
            self.add_sphere = gui.add_button("add sphere")
            self.add_sphere.on_click(lambda e: self._add("sphere", e.client))
            self.add_box = gui.add_button("add box")
            self.add_box.on_click(lambda e: self._add("box", e.client))
            # The shipped environments' meshes, one button each (a click carries no name to check).
            self.add_meshes: dict[str, viser.GuiButtonHandle] = {}
            for mesh, path in shipped_meshes().items():
                hint = f"The shipped mesh {path.name}, on the floor beside the strip."
                button = gui.add_button(f"add {mesh}", hint=hint)
                button.on_click(self._add_callback(mesh))
                self.add_meshes[mesh] = button
            self.remove = gui.add_button("remove selected")
            self.remove.on_click(self._on_remove)

        with self._folder("Display"):
            self.show: dict[str, viser.GuiCheckboxHandle] = {}
            labels = {
                "all_bubbles": "all bubbles (slow without a GPU)",
                "lines": "strip lines",
                "light_geometry": "light geometry (collision meshes)",
            }
            for field in ("bubbles", "all_bubbles", "lines", "ghosts", "robot", "light_geometry"):
                label = labels.get(field, field)
                box = gui.add_checkbox(label, initial_value=getattr(display, field))
                box.on_update(self._display_callback(field))
                self.show[field] = box
        self._stale: dict[str, tuple[object, float]] = {}  # widget -> (value shown, since when)

    # -- helpers -----------------------------------------------------------------------------
    def _folder(self, label: str) -> viser.GuiFolderHandle:
        folder = self.folders[label] = self.server.gui.add_folder(label)
        return folder

    def show_live(self, on: bool) -> None:
        """Show or hide the folders of the live strip (a replay hides them: its steps are not the
        live strip's, and the live controls would change nothing it shows); Display stays."""
        for label, folder in self.folders.items():
            if label != "Display" and folder.visible != on:
                folder.visible = on

    @staticmethod
    def tell(client: viser.ClientHandle | None, title: str, body: str, color: NoticeColor = "red") -> None:
        """Tell the client that sent something why it was not taken (no client: log only)."""
        log.info("%s: %s", title, body)
        if client is not None:
            try:
                client.add_notification(title, body, color=color, auto_close_seconds=6.0)
            except Exception:  # noqa: BLE001 - the client may be gone already
                log.debug("could not notify a client", exc_info=True)

    def _robot_choice(self, robot: str | RobotSpec) -> str:
        """The robot dropdown's option for ``robot``: its name, or a file robot's label (registered
        the first time, with its options shown to every browser; ``label (2)`` when the label is
        taken, e.g. by a named robot)."""
        if isinstance(robot, str):
            return robot
        with self._lock:
            for label, spec in self._file_robots.items():
                if spec == robot:
                    return label
            label, k = robot_label(robot), 1
            while label in robot_names() or label in self._file_robots:
                k += 1
                label = f"{robot_label(robot)} ({k})"
            self._file_robots[label] = robot
            if hasattr(self, "robot"):  # (not yet while the dropdown is being made)
                self.robot.options = self._robot_options()
            return label

    def _robot_options(self) -> list[str]:
        """The robot dropdown's options: every robot name, then the file robots run so far."""
        with self._lock:
            return [*robot_names(), *self._file_robots]

    def refresh_obstacles(self, controls: Controls) -> None:
        """Keep the selection dropdown's options in step with the obstacles of ``controls`` (from
        a callback, the Inbox's; from the publisher, a snapshot's): controls older than the ones
        shown already are ignored, so a snapshot never takes back an obstacle just added."""
        with self._lock:
            if controls.world_version < self._options_world:
                return
            self._options_world = controls.world_version
            options = _obstacle_options(controls)
            if list(self.selected.options) != options:
                current = self.selected.value
                self.selected.options = options
                if current in options:
                    show_value(self.selected, current)

    # -- callbacks ---------------------------------------------------------------------------
    def _param_callback(self, name: str, lo: float, hi: float) -> Callable[[viser.GuiEvent], None]:
        def callback(event: viser.GuiEvent) -> None:
            value = event.target.value
            with self._lock:
                previous = self._accepted[name]
                try:
                    v = float(value)
                    if not math.isfinite(v) or v < lo or v > hi:
                        raise ParameterError(f"{name} must be a number in [{lo:g}, {hi:g}], got {value!r}")
                    controls = self.inbox.set_param(name, v)
                    self._accepted[name] = v
                    self._accepted_version[name] = controls.version
                    return
                except (ParameterError, TypeError, ValueError) as exc:
                    error = str(exc)
            # Outside the lock: assigning the value runs this callback again (with a good value).
            event.target.value = previous  # put the last good value back, for every browser
            self.tell(event.client, f"{name} not changed", error)

        return callback

    def _add_callback(self, kind: str) -> Callable[[viser.GuiEvent], None]:
        def callback(event: viser.GuiEvent) -> None:
            self._add(kind, event.client)

        return callback

    def _display_callback(self, field: str) -> Callable[[viser.GuiEvent], None]:
        def callback(event: viser.GuiEvent) -> None:
            self.display = replace(self.display, **{field: bool(event.target.value)})
            self._on_display(self.display)

        return callback

    def _on_preset(self, event: viser.GuiEvent) -> None:
        name = event.target.value
        if event.client is None and name in (self._preset, self.latest().scene.name):
            return  # put back (or re-synced) by the app itself
        presets = shipped_scenes()
        if name == self._preset and name not in presets:
            return  # the scene file the app runs, chosen again: nothing to load
        if name not in presets:  # only the shipped files: never a path from a client
            self.tell(event.client, "unknown preset", f"{quoted(name)} is not a shipped scene")
            event.target.value = self._preset  # for every browser: viser has shown them the name
            return
        previous, self._preset = self._preset, name  # chosen while its file loads: reconcile keeps it
        try:
            scene = load_scene(presets[name])  # a file robot's first load takes seconds
        except EstripError as exc:
            self._preset = previous
            self.tell(event.client, f"cannot load {name}", str(exc))
            event.target.value = previous
            return
        self.inbox.request_build(f"scene {name}", lambda: build_setup(scene), keep_world=False)

    def _on_robot(self, event: viser.GuiEvent) -> None:
        name = event.target.value
        snap = self.latest()
        running = self._robot_choice(snap.scene.robot)
        if event.client is None:
            # The app itself showing what runs (sync_to, a put-back), never a wish: from a snapshot
            # older than the newest setup it would name the previous robot and switch back to it.
            return
        # Latest value wins: going back to the running robot cancels a pending switch.
        if name == running and self.inbox.snapshot().build is None:
            return
        target: str | RobotSpec | None = None
        if isinstance(name, str):  # a name, or the label of a file robot run before: never a path
            with self._lock:
                target = name if name in robot_names() else self._file_robots.get(name)
        if target is None:
            self.tell(event.client, "unknown robot", f"{quoted(name)} is not one of {', '.join(self._robot_options())}")
            event.target.value = running
            return
        robot: str | RobotSpec = target
        c = self.inbox.snapshot()
        scene = snap.scene
        self.inbox.request_build(
            f"robot {name}", lambda: build_setup(scene_for_robot(robot, scene, c.obstacles, c.params)), keep_world=True
        )

    def _on_task_mode(self, event: viser.GuiEvent) -> None:
        mode = event.target.value
        snap = self.latest()
        running = snap.scene.task.mode
        if event.client is None:  # the app showing what runs, never a wish (see _on_robot)
            return
        if mode == running and self.inbox.snapshot().build is None:
            return
        if mode not in TASK_MODES:
            self.tell(event.client, "unknown task mode", f"{quoted(mode)} is not one of {', '.join(TASK_MODES)}")
            event.target.value = snap.scene.task.mode
            return
        c = self.inbox.snapshot()
        # A frame belongs to end_effector mode alone: kept aside when leaving it, put back on return.
        task = snap.scene.task
        key = (snap.scene.name, snap.robot.name)
        if task.mode == "end_effector":
            self._task_frames[key] = task.frame
        frame = self._task_frames.get(key, task.frame) if mode == "end_effector" else None
        scene = replace(snap.scene, task=replace(task, mode=mode, frame=frame), obstacles=c.obstacles, params=c.params)
        self.inbox.request_build(f"task mode {mode}", lambda: build_setup(scene), keep_world=True)

    def _on_locked(self, event: viser.GuiEvent) -> None:
        text = event.target.value
        if event.client is None:  # the app showing what runs, never a wish (see _on_robot)
            return
        snap = self.latest()
        try:
            names = joint_list(text)
            if names == snap.scene.locked_joints and self.inbox.snapshot().build is None:
                return
            c = self.inbox.snapshot()
            scene = replace(snap.scene, obstacles=c.obstacles, params=c.params).with_locked_joints(snap.robot, names)
        except EstripError as exc:
            self.tell(event.client, "locked joints not changed", str(exc))
            event.target.value = locked_text(snap.scene)  # for every browser: viser has shown them the text
            return
        label = ", ".join(names) or "none"
        self.inbox.request_build(f"locked joints {label}", lambda: build_setup(scene), keep_world=True)

    def _on_play(self, event: viser.GuiEvent) -> None:
        if self.latest().at_goal and not self.inbox.snapshot().executing:
            self.tell(event.client, "at the goal", "reset strip to run the path again", color="yellow")
            return
        self.inbox.set_executing(not self.inbox.snapshot().executing)

    def show_execution(self, snap: LoopSnapshot) -> None:
        """The play button says what a click will do."""
        label = "pause execution" if snap.executing and not snap.at_goal else "play execution"
        if self.play.label != label:
            self.play.label = label

    def current_scene(self) -> Scene:
        """The scene as the user has it now: robot and plan being run, obstacles as placed, gains."""
        snap, c = self.latest(), self.inbox.snapshot()
        scripted = c.animate
        obstacles = tuple(o if (scripted and o.motion is not None) else replace(o, motion=None) for o in c.obstacles)
        return replace(snap.scene, obstacles=obstacles, params=c.params)

    def _on_save(self, event: viser.GuiEvent) -> None:
        scene = self.current_scene()
        text = json.dumps(scene.to_dict(), indent=1)
        if event.client is not None:
            event.client.send_file_download(f"{scene.name}.json", text.encode(), save_immediately=True)

    def on_drag(self, name: str, position: Any, wxyz: Any, client: viser.ClientHandle | None) -> None:
        """A gizmo moved (viser's event loop, in message order): its whole pose into the Inbox, or,
        refused, a request there to put the gizmo back (the publisher does it; nothing here
        touches the gizmo)."""
        try:
            self.inbox.move_obstacle(name, position, wxyz)
        except Exception as exc:  # noqa: BLE001 - a bad pose is the client's problem, not ours
            self.inbox.refuse_pose(name)
            self.tell(client, f"{name} not moved", str(exc))

    def _add(self, kind: str, client: viser.ClientHandle | None) -> None:
        """Add a sphere, a box or a shipped mesh (``kind``, from the button: see ``new_obstacle``)."""
        snap = self.latest()
        name = self.inbox.unique_name(kind)
        state = snap.state
        try:
            o = new_obstacle(kind, name, None if state is None else state.joint_positions)
            controls = self.inbox.add_obstacle(o)
        except EstripError as exc:
            self.tell(client, f"cannot add {kind}", str(exc))
            return
        self.refresh_obstacles(controls)
        show_value(self.selected, name)

    def _on_remove(self, event: viser.GuiEvent) -> None:
        name = self.selected.value
        if name == "(none)":
            self.tell(event.client, "nothing selected", "click an obstacle or pick it in 'selected'", color="yellow")
            return
        try:
            self.inbox.remove_obstacle(name)
        except EstripError as exc:
            self.tell(event.client, "cannot remove", str(exc))
        self.refresh_obstacles(self.inbox.snapshot())
        show_value(self.selected, "(none)")

    def select(self, name: str) -> None:
        """A click on an obstacle selects it."""
        self.refresh_obstacles(self.inbox.snapshot())
        if name in self.selected.options:
            show_value(self.selected, name)

    # -- from the publisher ------------------------------------------------------------------
    def reconcile(self, snap: LoopSnapshot, now: float) -> None:
        """Put back widget values the app never took. Viser stores a client's value and shows it
        to every browser first, then runs no callback at all if that client has left meanwhile
        (a NaN gain or a bogus preset sent just before disconnecting): such a value is put back
        once it has stood unchanged for ``STALE_SECONDS`` (a callback in flight is not raced;
        a snapshot a few updates behind a value just taken is not either)."""
        c = snap.controls
        wanted: dict[str, tuple[viser.GuiInputHandle[Any], object]] = {
            f"gain {n}": (h, self._accepted[n]) for n, h in self.sliders.items()
        }
        wanted["animate"] = (self.animate, c.animate)
        wanted.update({f"show {f}": (h, getattr(self.display, f)) for f, h in self.show.items()})
        if c.build is None:  # a switch being built shows its target meanwhile
            wanted["robot"] = (self.robot, self._robot_choice(snap.scene.robot))
            wanted["preset"] = (self.preset, self._preset)
            mode = snap.scene.task.mode
            if mode in TASK_MODES:
                wanted["task mode"] = (self.task_mode, mode)
            wanted["locked joints"] = (self.locked, locked_text(snap.scene))
        if self.selected.value not in self.selected.options:
            wanted["selected"] = (self.selected, "(none)")
        for key, (handle, good) in wanted.items():
            value = handle.value
            if _same(value, good):
                self._stale.pop(key, None)
                continue
            seen = self._stale.get(key)
            if seen is None or not _same(seen[0], value):
                self._stale[key] = (value, now)
            elif now - seen[1] >= STALE_SECONDS:
                del self._stale[key]
                log.info("putting back %s (%s was shown, never taken)", key, quoted(value))
                show_value(handle, good)

    def sync_to(self, snap: LoopSnapshot) -> None:
        """After a new setup: show its robot, task mode and gains (programmatic, no client), the
        gains from the controls of ``snap``."""
        robot = self._robot_choice(snap.scene.robot)  # a new file robot joins the options first
        if self.robot.value != robot:
            show_value(self.robot, robot)
        mode = snap.scene.task.mode
        if mode in TASK_MODES and self.task_mode.value != mode:
            show_value(self.task_mode, mode)
        if self.locked.value != locked_text(snap.scene):
            show_value(self.locked, locked_text(snap.scene))
        # Only gains that changed by something other than their slider (a preset) are shown;
        # under the lock that slider callbacks hold, so a value just moved is never put back.
        with self._lock:
            controls = snap.controls
            for name, h in self.sliders.items():
                lo, hi = GAIN_SLIDERS[name][1:3]
                v = float(np.clip(getattr(controls.params, name), lo, hi))
                if v != self._accepted[name] and controls.version >= self._accepted_version[name]:
                    self._accepted[name] = v
                    self._accepted_version[name] = controls.version
                    show_value(h, v)
        self.refresh_obstacles(snap.controls)

    def show_status(self, snap: LoopSnapshot, display_hz: float, now: float, loop_alive: bool = True) -> None:
        """Update the status area (inside the publisher's ``server.atomic()``)."""
        self.status.content = status_html(snap, loop_alive)
        self.metrics.content = metrics_markdown(snap, display_hz, snap.insertions, snap.removals)
        if snap.state is not None:
            c = snap.state.min_clearance
            self._history.append((now, min(c, 1.0) if math.isfinite(c) else 1.0, snap.loop_hz))

    def show_plot(self, now: float) -> None:
        """Redraw the live plot of the last ``PLOT_SECONDS``."""
        h = [x for x in self._history if x[0] >= now - PLOT_SECONDS]
        if len(h) < 2:
            return
        a = np.array(h)
        self.plot.data = (a[:, 0] - now, a[:, 1], a[:, 2])


#: Longest text the "locked joints" field takes [characters] (every joint of a large robot).
LOCKED_TEXT_MAX = 2000


def locked_text(scene: Scene) -> str:
    """What the "locked joints" field shows: the scene's locked joints, comma-separated."""
    return ", ".join(scene.locked_joints)


def joint_list(text: object) -> tuple[str, ...]:
    """The joint names a client typed in "locked joints": separated by commas or spaces.

    Raises:
        SceneError: not a string, or longer than :data:`LOCKED_TEXT_MAX`.
    """
    if not isinstance(text, str) or len(text) > LOCKED_TEXT_MAX:
        raise SceneError(f"joint names separated by commas, at most {LOCKED_TEXT_MAX} characters: not {quoted(text)}")
    return tuple(n for n in re.split(r"[,\s]+", text) if n)


def show_value(handle: viser.GuiInputHandle[Any], value: object) -> None:
    """``handle.value = value``: the value is sent to every browser. (viser 1.1 declares the
    setter of ``value`` apart from its getter, so type checkers take it as read-only.)"""
    handle.value = value  # type: ignore[misc]


def _obstacle_options(controls: Controls) -> list[str]:
    return ["(none)", *(o.name for o in controls.obstacles)]


def _same(a: object, b: object) -> bool:
    """Equal, with NaN equal to NaN (a NaN a client sent must not restart the clock forever)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b
