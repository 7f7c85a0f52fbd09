"""Bad client messages, fuzzed against a live app: it never crashes and keeps the last good state.

One app serves the whole module. Each hypothesis example is a batch of messages from a fresh
raw websocket client (viser may drop a client whose message it cannot decode: only that one):
GUI values of every type for every GUI component, gizmo poses with NaN, infinities, 1e300,
wrong lengths and zero or unnormalised quaternions, unknown GUI uuids, message types and node
names. After each batch the loop is still stepping, an observer client connected before the
batch still receives frames, a fresh client receives the whole scene, and everything the app
holds (gains, obstacle poses, robot and scene) is still valid.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from estrip_app.inbox import WORKSPACE_LIMIT
from estrip_app.panel import GAIN_SLIDERS
from estrip_app.server import AppConfig, EstripApp
from estrip_core.scene import shipped_scenes

from ..app.conftest import wait_until
from ..app.viser_ws import ViserClient
from .conftest import fuzz_settings

STATIC = (Path(__file__).resolve().parents[2] / "static" / "scenes").resolve()


@pytest.fixture(scope="module")
def app():
    a = EstripApp(AppConfig(port=0, light_geometry=True, animate=False)).start()
    try:
        assert a.wait_ready(30), "the app never published a first state"
        yield a
    finally:
        a.stop()


@pytest.fixture(scope="module")
def observer(app):
    """A well-behaved browser that stays connected through every batch."""
    with ViserClient(app.url) as c:
        c.wait_for(lambda c: c.node("/strip/lines") and c.gui_by_label_or_none("preset"), 15)
        yield c


@pytest.fixture(scope="module")
def gui(observer) -> dict[str, dict[str, Any]]:
    """Every GUI component the panel created, by uuid (as a browser receives them)."""
    with observer._lock:
        return {u: {**g, "props": dict(g["props"])} for u, g in observer.gui.items()}


# -- strategies ---------------------------------------------------------------------------------
I64 = st.integers(-(2**63), 2**63 - 1)
leaf = st.one_of(
    st.none(),
    st.booleans(),
    I64,
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.binary(max_size=8),
)
anything = st.recursive(
    leaf,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=5), inner, max_size=3)),
    max_leaves=8,
)
NASTY = [
    math.nan,
    math.inf,
    -math.inf,
    1e300,
    -1e300,
    1e6,
    -3.0,
    0,
    True,
    False,
    None,
    "",
    "nan",
    "1e9",
    "abc",
    [],
    [1.0, 2.0],
    {},
    {"value": 1},
    [[[[1]]]],
    "../../etc/passwd",
    "/etc/passwd",
    "crossing.json/../x",
    "crossing/../../../../etc/passwd",
    "../scenes/crossing",
    "crossing.json",
    "CROSSING",
    " crossing",
    "crossing\x00",
    "x" * 10_000,
]
gui_value = st.one_of(st.sampled_from(NASTY), anything)
number = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, 0.0, -0.0, 51.0, 1e9]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-60, 60),
    I64,
)
vector = st.one_of(
    st.lists(number, min_size=0, max_size=5),
    st.lists(number, min_size=3, max_size=4),
    st.sampled_from([[0.0, 0.0, 0.0, 0.0], [1e-12, 0.0, 0.0, 0.0], [5.0, 5.0, 5.0, 5.0], [1e300, 1e300, 0.0, 0.0]]),
    anything,
)
node_name = st.one_of(
    st.sampled_from(["/obstacles/ball", "/obstacles/ball/shape", "/obstacles/nosuch", "/robot/0", "/strip/lines", ""]),
    st.text(max_size=30),
)


def _valid_option(g: dict, value: Any) -> bool:
    """A dropdown value the app would act on (a robot, preset or task switch: not a bad input)."""
    return g["type"] == "GuiDropdownMessage" and isinstance(value, str) and value in g["props"].get("options", ())


@st.composite
def message(draw, gui: dict[str, dict[str, Any]]) -> dict[str, Any]:
    kind = draw(st.sampled_from(["gui", "gui", "gui", "pose", "pose", "uuid", "type", "fields", "click"]))
    if kind == "gui":
        # By creation order, not by uuid: the uuids are new each run (a reproducible choice).
        uuid = draw(st.sampled_from(sorted(gui, key=lambda u: gui[u]["props"].get("order", 0))))
        value = draw(gui_value.filter(lambda v: not _valid_option(gui[uuid], v)))
        updates: dict[str, Any] = {"value": value}
        if draw(st.integers(0, 9)) == 0:  # a property no widget has
            updates[draw(st.sampled_from(["no_such_prop", "__class__", "_impl", ""]))] = value
        return {"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates}
    if kind == "pose":
        return {
            "type": draw(
                st.sampled_from(
                    [
                        "TransformControlsUpdateMessage",
                        "TransformControlsUpdateMessage",
                        "TransformControlsDragStartMessage",
                        "TransformControlsDragEndMessage",
                    ]
                )
            ),
            "name": draw(st.one_of(st.just("/obstacles/ball"), node_name)),
            "wxyz": draw(vector),
            "position": draw(vector),
            "owner": "",
        }
    if kind == "uuid":
        return {"type": "GuiUpdateMessage", "uuid": draw(st.text(max_size=36)), "updates": {"value": draw(gui_value)}}
    if kind == "type":
        return {"type": draw(st.one_of(st.text(max_size=30), st.sampled_from(["", "GuiRemoveMessage"]))), "x": 1}
    if kind == "fields":  # a known type with missing, extra or wrong-typed fields
        t = draw(st.sampled_from(["GuiUpdateMessage", "TransformControlsUpdateMessage", "ViewerCameraMessage"]))
        return {"type": t, **draw(st.dictionaries(st.sampled_from(["uuid", "updates", "name", "junk"]), anything))}
    return {"type": "SceneNodeClickMessage", "name": draw(node_name), "instance_index": None, "ray_origin": [0, 0, 0]}


# -- checks -------------------------------------------------------------------------------------
class Baseline:
    """What the app ran before the fuzzing; it must still run it afterwards."""

    def __init__(self, app: EstripApp):
        snap = app.loop.latest
        self.robot, self.scene, self.generation = snap.robot.name, snap.scene.name, snap.generation


def check_healthy(app: EstripApp, observer: ViserClient, base: Baseline) -> None:
    assert app.loop.running and app.publisher._thread.is_alive()
    seq = app.loop.latest.seq
    t = time.monotonic()
    wait_until(lambda: app.loop.latest.seq > seq + 5, 10)  # the loop still steps
    # The observer (connected all along) is still served.
    assert not observer.closed, "a bad client's message dropped another client"
    observer.wait_for(lambda c: any(m.get("type") == "GuiUpdateMessage" for t_, m in c.messages[-50:] if t_ > t), 10)
    # Nothing the loop holds is out of its range.
    snap = app.loop.latest
    assert snap.robot.name == base.robot and snap.scene.name == base.scene and snap.generation == base.generation
    params = app.inbox.snapshot().params
    for name, (_, lo, hi, _) in GAIN_SLIDERS.items():
        v = getattr(params, name)
        assert math.isfinite(v) and (lo <= v <= hi or v == getattr(snap.scene.params, name)), (name, v)
    for o in app.inbox.snapshot().obstacles:
        assert np.all(np.isfinite(o.position)) and np.linalg.norm(o.position) <= WORKSPACE_LIMIT, o
        assert np.all(np.isfinite(o.wxyz)) and abs(np.linalg.norm(o.wxyz) - 1) < 1e-9, o
    # Every widget shows an accepted value again (a refused one is put back for every browser).
    panel = app.panel
    wait_until(lambda: all(panel.sliders[n].value == panel._accepted[n] for n in panel.sliders), 5)
    for n in panel.sliders:
        lo, hi = GAIN_SLIDERS[n][1:3]
        assert panel._accepted[n] == float(np.clip(getattr(params, n), lo, hi)), n
    # (A value sent by a client that left before viser dispatched it is put back within ~1.25 s.)
    wait_until(
        lambda: (
            panel.robot.value == base.robot
            and panel.preset.value == base.scene
            and panel.task_mode.value == snap.scene.task.mode
            and panel.selected.value in panel.selected.options
            and panel.animate.value == app.inbox.snapshot().animate
        ),
        5,
    )


def check_newcomer(app: EstripApp) -> None:
    with ViserClient(app.url) as late:
        late.wait_for(
            lambda c: (
                c.node("/strip/lines")
                and c.node("/robot/0")
                and c.node("/obstacles/ball")
                and c.gui_by_label_or_none("preset")
            ),
            15,
        )


def send_batch(app: EstripApp, batch: list[dict[str, Any]]) -> None:
    attacker = ViserClient(app.url)
    try:
        attacker.wait_for(lambda c: c.gui_by_label_or_none("preset"), 15)
        for m in batch:
            if attacker.closed:
                break  # viser dropped it (an undecodable message): acceptable, the rest are unaffected
            try:
                attacker.send(m)
            except Exception:  # noqa: BLE001 - the server closed this connection mid-batch
                break
        time.sleep(0.05)
    finally:
        attacker.close()
    settle(app)


def settle(app: EstripApp, quiet_s: float = 0.3, timeout: float = 5.0) -> None:
    """Wait until the Inbox has not changed for ``quiet_s``: viser dispatches a batch's messages
    after the client has sent them, so one example's last pose must not land in the next."""
    deadline = time.monotonic() + timeout
    version, since = app.inbox.snapshot().version, time.monotonic()
    while time.monotonic() < deadline:
        time.sleep(0.02)
        now = app.inbox.snapshot().version
        if now != version:
            version, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return


# -- tests --------------------------------------------------------------------------------------
def test_every_gui_component_and_gizmo_is_covered(app, gui):
    types = {g["type"] for g in gui.values()}
    for t in ("GuiSliderMessage", "GuiDropdownMessage", "GuiCheckboxMessage", "GuiButtonMessage"):
        assert t in types
    labels = {g["props"].get("label") for g in gui.values()}
    for label in ("preset", "robot", "task mode", "selected", "k_r repulsion", "animate obstacles", "add sphere"):
        assert label in labels
    assert "/obstacles/ball" in app.view.obstacles or "ball" in app.view.obstacles


@fuzz_settings(25)
@given(st.data())
def test_random_client_messages_never_hurt_the_app(app, observer, gui, data):
    base = Baseline(app)
    batch = data.draw(st.lists(message(gui), min_size=1, max_size=12), label="batch")
    send_batch(app, batch)
    check_healthy(app, observer, base)


@fuzz_settings(15)
@given(st.lists(st.tuples(vector, vector), min_size=1, max_size=6))
def test_random_gizmo_poses_keep_the_obstacle_valid(app, observer, poses):
    # The ball's script paused (an earlier test's random messages may have started it).
    if app.inbox.snapshot().animate:
        observer.set_gui("animate obstacles", False)
        wait_until(lambda: not app.inbox.snapshot().animate, 5)
        settle(app)
    base = Baseline(app)
    ball = next(o for o in app.inbox.snapshot().obstacles if o.name == "ball")
    # Where the ball is shown (and certified against): a paused script holds it where it was,
    # which is not its Inbox pose (the script's start). Its gizmo shows that held pose
    # (tests/app/test_paused_script.py), and the drag's start reports the gizmo's pose: the ball
    # is placed there, the world the strip sees does not change, the script stops.
    held = next(o for o in app.loop.latest.obstacles if o.name == "ball").position.copy()
    batch = [{"type": "TransformControlsDragStartMessage", "name": "/obstacles/ball", "owner": ""}]
    batch += [
        {"type": "TransformControlsUpdateMessage", "name": "/obstacles/ball", "wxyz": q, "position": p, "owner": ""}
        for p, q in poses
    ]
    batch.append({"type": "TransformControlsDragEndMessage", "name": "/obstacles/ball", "owner": ""})
    send_batch(app, batch)
    check_healthy(app, observer, base)
    now = next(o for o in app.inbox.snapshot().obstacles if o.name == "ball")
    accepted = [p for p, q in poses if _acceptable(p, q)]
    if not accepted:
        # Every pose refused: it has not moved (from where it was, or from where it was shown).
        assert np.array_equal(now.position, ball.position) or np.array_equal(now.position, held), now.position


def _acceptable(p, q) -> bool:
    try:
        p, q = np.asarray(p, float).reshape(3), np.asarray(q, float).reshape(4)
    except (TypeError, ValueError, OverflowError):
        return False
    with np.errstate(all="ignore"):
        return bool(
            np.all(np.isfinite(p))
            and np.all(np.isfinite(q))
            and np.linalg.norm(p) <= WORKSPACE_LIMIT
            and np.linalg.norm(q) > 1e-9
            and np.isfinite(np.linalg.norm(q))
        )


def test_a_newcomer_gets_the_whole_scene_after_the_fuzzing(app, observer):
    check_newcomer(app)
    assert app.publisher.errors == 0


# -- part 6: no path from a client reaches the filesystem ---------------------------------------
PATHS = [
    "../../etc/passwd",
    "/etc/passwd",
    "crossing.json/../x",
    "../scenes/crossing",
    "crossing.json",
    "./crossing",
    "static/scenes/crossing.json",
    "~/.ssh/id_rsa",
    "\\\\server\\share",
    "crossing\x00",
    "file:///etc/passwd",
]


def test_the_preset_dropdown_offers_only_the_shipped_scenes(app, gui):
    preset = next(g for g in gui.values() if g["props"].get("label") == "preset")
    assert sorted(preset["props"]["options"]) == sorted(shipped_scenes())
    for path in shipped_scenes().values():
        assert path.resolve().parent == STATIC


@pytest.mark.parametrize("value", PATHS)
def test_a_preset_that_is_a_path_is_refused_and_nothing_is_opened(app, observer, monkeypatch, value):
    import builtins
    import io

    import app.panel as panel_module

    opened: list[str] = []
    loaded: list[str] = []
    real_open, real_io_open, real_load = builtins.open, io.open, panel_module.load_scene

    def spy_open(file, *args, **kwargs):
        opened.append(str(file))
        return real_open(file, *args, **kwargs)

    def spy_io_open(file, *args, **kwargs):
        opened.append(str(file))
        return real_io_open(file, *args, **kwargs)

    def spy_load(path):
        loaded.append(str(path))
        return real_load(path)

    monkeypatch.setattr(builtins, "open", spy_open)
    monkeypatch.setattr(io, "open", spy_io_open)
    monkeypatch.setattr(panel_module, "load_scene", spy_load)
    base = Baseline(app)
    n = len(observer.notifications())
    with ViserClient(app.url) as c:
        c.wait_for(lambda c: c.gui_by_label_or_none("preset"), 15)
        c.set_gui("preset", value)
        c.wait_for(lambda c: any("preset" in m["title"] for m in c.notifications()), 5)  # told why
    # Every browser sees the dropdown back on the running scene, and the loop runs it still.
    wait_until(lambda: app.panel.preset.value == base.scene, 5)
    observer.wait_for(lambda c: c.gui_by_label("preset").get("value") == base.scene, 5)
    monkeypatch.undo()
    assert loaded == [], f"load_scene was called with {loaded}"
    outside = [p for p in opened if not Path(p).resolve().is_relative_to(STATIC)]
    assert not any(value.split("/")[-1] in p or "passwd" in p for p in outside), outside
    check_healthy(app, observer, base)
    assert len(observer.notifications()) == n  # only the sender was told
