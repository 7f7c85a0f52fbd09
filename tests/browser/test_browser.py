"""The app in a real browser: Debian's Chromium driven by Playwright (software WebGL).

Locally these skip, saying why, when Chromium or Playwright is missing; ``.ci/run`` installs
both and sets ``ESTRIP_REQUIRE_BROWSER=1``, which turns the skip into a failure.
Assertions are on what the page shows (pixels) and on what reaches the server.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from estrip_app.camera import framing
from estrip_app.server import AppConfig, EstripApp
from estrip_core import load_robot, load_scene, shipped_results, shipped_scenes
from estrip_core.obstacles import wxyz_to_matrix

CHROMIUM = os.environ.get("ESTRIP_CHROMIUM", "/usr/bin/chromium")
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
VIEWPORT = {"width": 960, "height": 640}
SHOTS = Path(os.environ.get("ESTRIP_SHOTS", "/tmp/estrip-shots"))


def _browser_or_skip():
    why = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        why = "playwright is not installed (pip install playwright)"
    if why is None and not (Path(CHROMIUM).exists() or shutil.which(CHROMIUM)):
        why = f"Chromium not found at {CHROMIUM} (apt-get install -y chromium)"
    if why is not None:
        if os.environ.get("ESTRIP_REQUIRE_BROWSER") == "1":
            pytest.fail(f"browser tests are required here but {why}")
        pytest.skip(why)
    return sync_playwright


@pytest.fixture(scope="module")
def browser():
    sync_playwright = _browser_or_skip()
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        yield b
        b.close()


@pytest.fixture
def app():
    a = EstripApp(AppConfig(port=0, light_geometry=True, animate=False)).start()
    assert a.wait_ready(20)
    yield a
    a.stop()


def _start_camera() -> tuple[tuple[float, ...], tuple[float, ...]]:
    scene = load_scene(shipped_scenes()["crossing"])
    view = framing(scene, load_robot(scene.robot))
    return view.position, view.look_at


#: The camera pose the app gives a new client: the default crossing scene's framing
#: (app/camera.py), position and look-at point [m].
START_CAMERA = _start_camera()


@pytest.fixture
def camera_reports(app) -> list[tuple[np.ndarray, np.ndarray]]:
    return _camera_reports(app)


@pytest.fixture
def page(browser, app, camera_reports):
    pg = browser.new_page(viewport=VIEWPORT)
    pg.goto(app.url)
    _wait(lambda: len(app.server.get_clients()) == 1, 30)
    client = next(iter(app.server.get_clients().values()))
    _wait(lambda: client.camera.image_width == VIEWPORT["width"], 30)
    _reported(camera_reports, *START_CAMERA)
    time.sleep(3.0)  # let software WebGL draw a few frames
    yield pg
    pg.close()


def _camera_reports(app) -> list[tuple[np.ndarray, np.ndarray]]:
    """A list that fills with each camera pose (position, look-at point) the browser reports.

    A camera pose set from the server is written into viser's server-side camera state at once,
    before the browser has it; only the browser's own reports say what it renders."""
    reports: list[tuple[np.ndarray, np.ndarray]] = []

    @app.server.on_client_connect
    async def _(client) -> None:  # async: runs on viser's event loop before its next message
        client.camera.on_update(lambda cam: reports.append((np.array(cam.position), np.array(cam.look_at))))

    return reports


def _reported(reports: list, position, look_at, timeout: float = 30.0) -> None:
    """Wait until the browser's latest camera report is ``position``, ``look_at``."""

    def there() -> bool:
        return (
            bool(reports)
            and np.allclose(reports[-1][0], position, atol=1e-3)
            and np.allclose(reports[-1][1], look_at, atol=1e-3)
        )

    try:
        _wait(there, timeout)
    except AssertionError:
        raise AssertionError(f"the browser's camera is not at {position}, {look_at}: reports {reports[-3:]}") from None


def _wait(predicate, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"condition not met within {timeout} s")


def _shot(page, name: str, timeout: float = 40.0) -> np.ndarray:
    """A screenshot once the page has settled (software WebGL fades in and draws slowly):
    two consecutive shots a second apart that differ in under 0.5 % of the 3D view's pixels."""
    from PIL import Image

    SHOTS.mkdir(parents=True, exist_ok=True)
    path = SHOTS / f"{name}.png"
    previous = None
    deadline = time.monotonic() + timeout
    while True:
        page.screenshot(path=str(path))
        img = np.asarray(Image.open(path).convert("RGB")).astype(int)
        if previous is not None and _changed(img, previous).mean() < 0.005 or time.monotonic() > deadline:
            return img
        previous = img
        time.sleep(1.0)


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pixels of the 3D view (left of the GUI panel) that differ clearly between two shots."""
    view = slice(0, 600)
    return np.abs(a[:, view] - b[:, view]).sum(axis=2) > 60


def _redraw(app, page, field: str, value: bool) -> None:
    frames = app.publisher.frames
    app.panel.show[field].value = value
    _wait(lambda: app.publisher.frames > frames + 2, 10)


def _green(shot: np.ndarray) -> np.ndarray:
    """Pixels of the 3D view drawn green (the connected strip's colour)."""
    view = shot[:, :600]
    return (view[:, :, 1] > view[:, :, 0] + 30) & (view[:, :, 1] > view[:, :, 2] + 20)


def test_page_shows_robot_and_strip(app, page):
    # Looked at once the status says the strip is certified and the page has drawn it, as a
    # person would: on CI runs under load a shot was taken, settled, before the software
    # renderer had drawn the first certified strip (290 green pixels). A person waits up to a
    # minute for it; the strip must then be there.
    page.locator('[data-status="valid"]').wait_for(timeout=30_000)
    deadline = time.monotonic() + 60.0
    full = _shot(page, "full")
    while _green(full).sum() <= 1000 and time.monotonic() < deadline:
        time.sleep(1.0)
        full = _shot(page, "full")
    _redraw(app, page, "robot", False)
    no_robot = _shot(page, "no_robot")
    _redraw(app, page, "robot", True)
    _redraw(app, page, "lines", False)
    _redraw(app, page, "bubbles", False)
    _redraw(app, page, "ghosts", False)
    no_strip = _shot(page, "no_strip")
    robot_pixels = int(_changed(full, no_robot).sum())
    strip_pixels = int(_changed(full, no_strip).sum())
    assert robot_pixels > 1500, f"hiding the robot changed only {robot_pixels} pixels"
    assert strip_pixels > 3000, f"hiding the strip changed only {strip_pixels} pixels"
    # The strip is drawn green (connected hulls) and the obstacle orange.
    view = full[:, :600]
    green = _green(full)
    orange = (view[:, :, 0] > 200) & (view[:, :, 1] > 100) & (view[:, :, 1] < 190) & (view[:, :, 2] < 90)
    assert green.sum() > 1000 and orange.sum() > 100
    assert page.locator('[data-status="valid"]').count() == 1  # the badge (not "INVALID")


def test_slider_moved_in_the_page_reaches_the_server(app, page):
    uuid = app.panel.sliders["k_r"]._impl.uuid
    track = page.locator(f'[id="{uuid}"]')
    # As a person does: the slider in view, clicked once the panel has stopped moving (the
    # status lines above it fill in as the first strips arrive; a box read during that reflow
    # put the click beside the track when CI's cores were busy).
    page.locator('[data-status="valid"]').wait_for(timeout=30_000)  # the first strips are in
    track.evaluate("el => el.scrollIntoView({block: 'center'})")
    box = _settled_box(track)
    page.mouse.click(box["x"] + 0.5 * box["width"], box["y"] + box["height"] / 2)  # k_r range 0..10
    _wait(lambda: abs(app.loop.latest.params.k_r - 5.0) < 0.6, 10)
    assert app.loop.latest.params.k_r != 1.0


def _project(camera, p: np.ndarray) -> tuple[float, float]:
    """Page pixel of world point ``p`` [m] (viser cameras: OpenCV, +z forward). The view fills the
    page; the camera's own image size is not used: viser renders (and reports) at a lower
    resolution when frames are slow, e.g. 720 x 480 for the 960 x 640 page."""
    R = wxyz_to_matrix(np.asarray(camera.wxyz, float))
    pc = R.T @ (np.asarray(p, float) - np.asarray(camera.position, float))
    width, height = VIEWPORT["width"], VIEWPORT["height"]
    f = (height / 2) / np.tan(camera.fov / 2)
    return width / 2 + f * pc[0] / pc[2], height / 2 + f * pc[1] / pc[2]


def test_gizmo_dragged_with_the_mouse_deforms_the_strip(app, page):
    camera = next(iter(app.server.get_clients().values())).camera
    ball = next(o for o in app.inbox.snapshot().obstacles if o.name == "ball")
    scale = app.view.obstacles["ball"][1].scale
    plan_y = app.loop.latest.state.joint_positions[:, :, 1].min()
    # Grab the gizmo's y arrow and pull the ball 1.15 m towards the planned path.
    grab = ball.position + [0.0, 0.7 * scale, 0.0]
    x0, y0 = _project(camera, grab)
    x1, y1 = _project(camera, grab - [0.0, 1.15, 0.0])
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, 21):
        page.mouse.move(x0 + (x1 - x0) * k / 20, y0 + (y1 - y0) * k / 20)
        time.sleep(0.03)
    page.mouse.up()
    _wait(lambda: next(o for o in app.inbox.snapshot().obstacles if o.name == "ball").position[1] < 0.8, 10)
    moved = next(o for o in app.inbox.snapshot().obstacles if o.name == "ball")
    np.testing.assert_allclose(moved.position[[0, 2]], ball.position[[0, 2]], atol=1e-6)  # along y only
    _wait(lambda: app.loop.latest.state.joint_positions[:, :, 1].min() < plan_y - 0.03, 10)
    assert app.loop.latest.state.valid
    _shot(page, "dragged")


@pytest.fixture
def replay_app():
    a = EstripApp(
        AppConfig(port=0, light_geometry=True, animate=False, replay=str(shipped_results()["crossing"]))
    ).start()
    assert a.wait_ready(20)
    yield a
    a.stop()


def _open(browser, app):
    pg = browser.new_page(viewport=VIEWPORT)
    pg.goto(app.url)
    _wait(lambda: len(app.server.get_clients()) == 1, 30)
    client = next(iter(app.server.get_clients().values()))
    _wait(lambda: client.camera.image_width == VIEWPORT["width"], 30)
    time.sleep(3.0)
    return pg


def test_a_replay_shows_the_strip_and_the_timeline(browser, replay_app):
    app = replay_app
    page = _open(browser, app)
    try:
        feed = app.feed
        feed.replay.inbox.seek(20)
        _wait(lambda: feed.latest.replay.index == 20 and app.publisher.last_published.replay.index == 20, 10)
        shot = _shot(page, "replay")
        view = shot[:, :600]
        green = (view[:, :, 1] > view[:, :, 0] + 30) & (view[:, :, 1] > view[:, :, 2] + 20)
        assert green.sum() > 1000, "no strip drawn"
        badge = page.locator('[data-step="20"]')
        assert badge.count() == 1 and "REPLAY" in badge.inner_text()
        track = page.locator(f'[id="{app.replay_panel.step._impl.uuid}"]')
        assert track.is_visible()
        box = track.bounding_box()
        assert box is not None and box["x"] > 600  # in the panel, beside the 3D view
        assert page.get_by_text("play replay").is_visible() and page.get_by_text("back to live").is_visible()
        assert not page.get_by_text("k_c contraction").is_visible()  # the live folders are hidden
        # A click on the timeline in the page seeks there on the server.
        n = feed.replay.n_steps
        page.mouse.click(box["x"] + 0.75 * box["width"], box["y"] + box["height"] / 2)
        _wait(lambda: abs(feed.latest.replay.index - 0.75 * (n - 1)) <= 0.1 * n, 10)
        _shot(page, "replay_seek")
    finally:
        page.close()


def test_the_live_app_opens_a_shipped_replay_and_goes_back(browser, app, page):
    # The Replay folder is below the live ones; the live status above it changes height now and
    # then, so the input is scrolled to by hand and clicked where it is (not "when stable").
    dropdown = page.locator(f'[id="{app.replay_panel.shipped._impl.uuid}"]')
    dropdown.evaluate("e => e.scrollIntoView({block: 'center'})")
    dropdown.click(force=True)
    page.get_by_role("option", name="execute_moving").click(force=True)
    _wait(lambda: app.feed.replay is not None and app.feed.replay.label == "execute_moving", 20)
    _wait(lambda: page.locator('[data-step="0"]').count() == 1, 20)
    _shot(page, "replay_opened")
    page.get_by_text("back to live").click(force=True)
    _wait(lambda: app.feed.replay is None and not app.loop.paused, 10)
    _wait(lambda: page.get_by_text("k_c contraction").is_visible(), 10)


def _settled_box(locator, timeout: float = 30.0) -> dict:
    """The locator's bounding box once two reads 0.1 s apart agree (a scroll has ended).

    Software WebGL draws the page at 1-2 frames/s for its first ten seconds or so (measured with
    requestAnimationFrame: 1.3-2.3 frames/s at 5 and 10 s, 7-22 from 15 s on), and a layout
    read waits for a frame: 10 s once ran out on CI with the box already where it settled."""
    deadline = time.monotonic() + timeout
    box = locator.bounding_box()
    while time.monotonic() < deadline:
        time.sleep(0.1)
        again = locator.bounding_box()
        if again == box and box is not None:
            return box
        box = again
    raise AssertionError(f"the box of {locator} did not settle within {timeout} s: {box}")


def _inside_convex(corners: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Pixels (rows, columns of ``shape``) inside the convex polygon of image points ``corners``
    (k, 2) as (x, y), in either winding: a boolean mask."""
    ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]]
    signs = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        signs.append((b[0] - a[0]) * (ys - a[1]) - (b[1] - a[1]) * (xs - a[0]))
    S = np.stack(signs)
    return np.all(S >= 0, axis=0) | np.all(S <= 0, axis=0)


def _orange(img: np.ndarray) -> np.ndarray:
    """Pixels of the obstacles' orange (230, 150, 40), lit or in shade."""
    r, g, b = img[:, :, 0], img[:, :, 1], img[:, :, 2]
    return (r > 110) & (r > g + 25) & (g > b + 25)


def _green(img: np.ndarray) -> np.ndarray:
    """Pixels of the strip's green (connected hulls: lines and bubbles)."""
    return (img[:, :, 1] > img[:, :, 0] + 30) & (img[:, :, 1] > img[:, :, 2] + 20)


def test_the_workshop_preset_picked_in_the_page_shows_its_furniture_and_the_strip(app, page, camera_reports):
    # Pick the preset as a person does: open the dropdown, click the option (with the mouse at
    # their boxes: a locator's click waits for a quiet page, which software WebGL never is).
    # The panel scrolls: the dropdown sits below the fold of a 640-pixel page, as a person finds it.
    dropdown = page.locator(f'[id="{app.panel.preset._impl.uuid}"]')
    dropdown.evaluate("el => el.scrollIntoView({block: 'nearest'})")  # no actionability wait (see above)
    box = _settled_box(dropdown)
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    option = page.get_by_role("option", name="workshop", exact=True)
    option.wait_for(timeout=30_000)
    option.evaluate("el => el.scrollIntoView({block: 'nearest'})")  # the list scrolls too
    box = _settled_box(option)
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    _wait(lambda: app.loop.latest.scene.name == "workshop" and app.loop.latest.state is not None, 60)
    _wait(lambda: app.publisher.last_published.scene.name == "workshop", 10)
    _wait(lambda: {"table", "shelf"} <= set(app.view.obstacles), 10)
    camera = next(iter(app.server.get_clients().values())).camera
    camera.position, camera.look_at = (-0.6, -3.8, 2.4), (2.2, 0.2, 0.5)  # the whole workshop left of the panel
    _reported(camera_reports, (-0.6, -3.8, 2.4), (2.2, 0.2, 0.5))  # as the browser reports it

    def furniture(full: np.ndarray) -> list[str]:
        """What is wrong with a shot without the strip: the table's top (most of its projected
        quadrilateral; the ball's gizmo covers some) or the shelf's back panel (it faces the
        camera, clear of the gizmos) not drawn orange where they project."""
        wrong = []
        # The table (static/environments/table.stl at (1.4, 0.8)): its top, 1.2 x 0.7 m at 0.74 m.
        top = [(0.8, 0.45, 0.74), (2.0, 0.45, 0.74), (2.0, 1.15, 0.74), (0.8, 1.15, 0.74)]
        quad = np.array([_project(camera, np.array(c)) for c in top])
        inside = _inside_convex(quad, full.shape[:2])
        inside[:, 600:] = False  # the panel
        if inside.sum() < 500:
            wrong.append(f"the table's top is out of view: {quad.round().tolist()}")
        elif (share := _orange(full)[inside].mean()) <= 0.5:
            wrong.append(f"the table is not drawn in its top's outline {quad.round().tolist()}: {share:.2f} orange")
        for name, point in (("shelf", (2.3, -0.95, 1.25)),):
            x, y = (int(round(v)) for v in _project(camera, np.array(point)))
            if not (0 <= x < 600 and 0 <= y < VIEWPORT["height"]):
                wrong.append(f"the {name} is out of view at ({x}, {y})")
                continue
            window = _orange(full[max(0, y - 8) : y + 9, max(0, x - 8) : x + 9])
            if window.mean() <= 0.6:
                wrong.append(f"the {name} is not drawn at ({x}, {y}): {window.mean():.2f} orange")
        return wrong

    # The furniture is judged with the strip hidden (it is drawn in front of the table's top),
    # then the strip is shown again and must add its green. Software WebGL draws the new
    # scene's meshes over several settled-looking frames: the furniture has 30 s to appear
    # where it projects.
    for field in ("lines", "bubbles", "ghosts"):
        _redraw(app, page, field, False)
    deadline = time.monotonic() + 30.0
    while (wrong := furniture(no_strip := _shot(page, "workshop_no_strip"))) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not wrong, "; ".join(wrong) + f" (camera {camera.position}, {camera.look_at}, fov {camera.fov})"
    assert _orange(no_strip[:, :600]).sum() > 8000  # table and shelf are large; the ball alone is not
    for field in ("lines", "bubbles", "ghosts"):
        _redraw(app, page, field, True)
    full = _shot(page, "workshop")
    assert _green(full[:, :600]).sum() > 1000  # the strip: lines and bubbles
    assert int(_changed(full, no_strip).sum()) > 3000, "showing the strip changed little: it was not drawn"
    assert page.locator('[data-status="valid"]').count() == 1
