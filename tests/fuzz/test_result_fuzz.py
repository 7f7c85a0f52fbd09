"""Bad result files, fuzzed like the scene files: every input reads into a result whose steps replay,
or is one clear ResultError; an upload never makes the server read a path it names; and a live app
with a replay open survives random replay widget values and uploads of fuzzed results.

The inputs start from the shipped replays (cut to a few steps) and are mutated with the scene
fuzz's mutations (keys deleted, values replaced by NaN, infinities, huge numbers, wrong types,
wrong lengths, unknown keys, deep nesting), or are raw bytes.
"""

from __future__ import annotations

import copy
import json
import math
import time
import uuid
import warnings
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from hypothesis import event, given
from hypothesis import strategies as st

from estrip_app.replay_panel import SPEEDS
from estrip_app.server import AppConfig, EstripApp
from estrip_core import ResultError, ResultReplay, decode_result, load_result, parse_result, shipped_results
from estrip_core.results import environments_dir

from ..app.conftest import wait_until
from ..app.viser_ws import ViserClient
from .conftest import fuzz_settings
from .test_scene_fuzz import NASTY, SPECIAL_FILES, _get, _paths, json_value, mutation

REPLAYS = shipped_results()
REPLAYS_DIR = next(iter(REPLAYS.values())).parent


def _cut(doc: dict, steps: int = 3) -> dict:
    return {**doc, "steps": doc["steps"][:steps]}


BASES = {name: _cut(json.loads(path.read_text())) for name, path in REPLAYS.items()}
RAW = {name: json.dumps(doc).encode() for name, doc in BASES.items()}


@st.composite
def mutated_result(draw) -> Any:
    doc = copy.deepcopy(BASES[draw(st.sampled_from(sorted(BASES)))])
    for _ in range(draw(st.integers(1, 3))):
        doc = draw(mutation(doc))
    return doc


def check_error(exc: BaseException) -> str:
    assert isinstance(exc, ResultError), f"{type(exc).__name__} instead of ResultError: {exc!r}"
    message = str(exc)
    assert message and "\n" not in message and len(message) <= 600, f"not one clear line: {message[:800]!r}"
    return message


def check_read(read) -> None:
    """``read()`` gives a result that replays (every step, no NaN warnings) or one clear ResultError."""
    t = time.monotonic()
    try:
        result = read()
    except Exception as exc:  # noqa: BLE001 - the type is what is checked
        event("refused: " + check_error(exc).split(" ")[1])
        return
    finally:
        assert time.monotonic() - t < 10.0, "reading took too long"
    if result.scene is None:
        event("read, no scene")
        return
    event("read and replayed")
    replay = ResultReplay(result)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # an overflow or NaN in the numbers is a finding
        for k in range(len(replay)):
            state = replay.state(k)
            assert state.n_configs == len(result.steps[k].configurations)
            assert np.all(np.isfinite(state.joint_positions))


@fuzz_settings(150)
@given(mutated_result())
def test_mutated_results_read_and_replay_or_fail_clearly(doc):
    check_read(lambda: parse_result(doc, name="fuzz", base_dir=REPLAYS_DIR))


@st.composite
def file_names(draw) -> Any:
    return draw(
        st.one_of(
            st.sampled_from(
                ["/etc/passwd", "../../etc/passwd", "table.stl", "../environments/shelf.glb", "C:\\x\\table.stl"]
            ),
            st.sampled_from([str(environments_dir() / "table.stl"), str(Path(__file__).resolve())]),
            st.text(max_size=30),
            st.sampled_from(NASTY),
        )
    )


@fuzz_settings(80)
@given(mutated_result(), st.lists(file_names(), max_size=3))
def test_an_upload_never_reads_a_path_it_names(doc, names):
    """A document not from disk (base_dir None) reads only the shipped environment files."""
    if isinstance(doc, dict) and isinstance(doc.get("scene"), dict):
        files = [p for p in _paths(doc["scene"]) if p and p[-1] == "file"]
        for path, name in zip(files, names, strict=False):
            _get(doc["scene"], path[:-1])["file"] = copy.deepcopy(name)
    try:
        result = parse_result(doc, name="upload")
    except Exception as exc:  # noqa: BLE001
        check_error(exc)
        return
    if result.scene is not None:
        assert isinstance(result.scene.robot, str), "an upload named a robot's files"
        for o in result.scene.obstacles:
            if o.shape == "mesh" or (o.shape == "points" and o.geometry.source != "inline"):
                assert Path(o.geometry.source).parent == environments_dir(), o.geometry.source


@fuzz_settings(40)
@given(st.sampled_from(sorted(RAW)), st.data())
def test_truncated_and_byte_mutated_files_read_or_fail_clearly(tmp_path_factory, name, data):
    raw = RAW[name]
    how = data.draw(st.sampled_from(["truncate", "bytes", "splice"]))
    if how == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    elif how == "bytes":
        for _ in range(data.draw(st.integers(1, 4))):
            i = data.draw(st.integers(0, len(raw)))
            raw = raw[:i] + data.draw(st.binary(min_size=1, max_size=4)) + raw[i + 1 :]
    else:
        i = data.draw(st.integers(0, len(raw)))
        raw = raw[:i] + data.draw(st.sampled_from([b"\xff\xfe", b"\x00", b"NaN", b"1e999", b"[[[[", b"}}"])) + raw[i:]
    path = tmp_path_factory.mktemp("result") / "bad.json"
    path.write_bytes(raw)
    check_read(lambda: load_result(path))
    check_read(lambda: parse_result(decode_result(raw, "upload.json"), name="upload"))


@pytest.mark.parametrize("case", sorted(SPECIAL_FILES))
def test_special_files_fail_clearly(tmp_path, case):
    path = tmp_path / "bad.json"
    path.write_bytes(SPECIAL_FILES[case])
    with pytest.raises(ResultError) as err:
        load_result(path)
    check_error(err.value)


# -- a live app with a replay open ------------------------------------------------------------
@pytest.fixture(scope="module")
def app():
    a = EstripApp(AppConfig(port=0, light_geometry=True, animate=False, replay=str(REPLAYS["crossing"]))).start()
    try:
        assert a.wait_ready(30)
        yield a
    finally:
        a.stop()


REPLAY_WIDGETS = ("step", "speed", "play replay", "pause replay", "shipped result", "open a saved result")

upload_bytes = st.one_of(
    st.binary(max_size=200),
    mutated_result().map(lambda d: json.dumps(d, allow_nan=True).encode()),
    st.sampled_from(sorted(RAW)).map(lambda n: RAW[n][: len(RAW[n]) // 2]),
)


def _upload(c: ViserClient, data: bytes) -> None:
    button = c.gui_by_label("open a saved result")["uuid"]
    transfer = uuid.uuid4().hex
    c.send(
        {
            "type": "FileTransferStartUpload",
            "source_component_uuid": button,
            "transfer_uuid": transfer,
            "filename": "fuzz.json",
            "mime_type": "application/json",
            "part_count": 1 if data else 0,
            "size_bytes": len(data),
        }
    )
    if data:
        c.send(
            {
                "type": "FileTransferPart",
                "source_component_uuid": button,
                "transfer_uuid": transfer,
                "part_index": 0,
                "content": data,
            }
        )


@fuzz_settings(25)
@given(
    st.lists(
        st.one_of(
            st.tuples(st.sampled_from(REPLAY_WIDGETS[:5]), st.one_of(st.sampled_from(NASTY), json_value)),
            st.tuples(st.just("upload"), upload_bytes),
            st.tuples(st.just("drag"), st.sampled_from([(0.0, 0.0, 9.0), (math.nan, 0.0, 0.0)])),
        ),
        min_size=1,
        max_size=6,
    )
)
def test_random_replay_inputs_never_hurt_the_app(app, actions):
    with ViserClient(app.url) as c:
        c.wait_for(lambda c: c.gui_by_label_or_none("open a saved result"), 15)
        for what, value in actions:
            try:
                if what == "upload":
                    _upload(c, value)
                elif what == "drag":
                    c.drag("/obstacles/ball", value)
                elif c.gui_by_label_or_none(what) is not None:
                    c.set_gui(what, copy.deepcopy(value))
            except (TypeError, OverflowError, msgspec.EncodeError):
                event("not sendable")  # msgpack cannot carry it (an integer beyond 64 bits): no client can send it
        time.sleep(0.3)
    feed = app.feed
    assert app.publisher._thread.is_alive() and app.publisher.errors == 0
    wait_until(lambda: feed.replay is None or feed.replay.running, 5)
    if feed.replay is not None:  # an upload that parsed may have opened: still a sane replay
        frame = feed.latest.replay
        assert frame is not None and 0 <= frame.index < frame.n_steps and frame.speed in SPEEDS.values()
    # Whatever was opened, the shipped crossing replay still opens, and the live strip still runs.
    assert app.replay_panel.open(lambda: load_result(REPLAYS["crossing"]), "crossing", None)
    wait_until(lambda: feed.latest.replay is not None and feed.latest.replay.label == "crossing", 5)
    feed.close()
    seq = app.loop.latest.seq
    wait_until(lambda: app.loop.latest.seq > seq + 5, 10)
    feed.open(ResultReplay(load_result(REPLAYS["crossing"])), "crossing")
