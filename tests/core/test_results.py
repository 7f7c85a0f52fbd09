"""Result files read back (estrip_core.results): every result ``estrip run`` writes replays, its
scene round-trips (files included), and a malformed or foreign one is one clear ResultError."""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from estrip_core import (
    ResultError,
    ResultReplay,
    Status,
    decode_result,
    load_result,
    load_scene,
    parse_result,
    parse_scene,
    run_scene,
    shipped_results,
    shipped_scenes,
)
from estrip_core.results import MAX_RESULT_BYTES, environments_dir

ROOT = Path(__file__).resolve().parents[2]


def short_scene(name: str, steps: int = 3):
    """A shipped scene cut to a few steps."""
    scene = load_scene(shipped_scenes()[name])
    return replace(scene, duration=steps * scene.dt, updates_per_step=min(scene.updates_per_step, 2))


def short_result(name: str, steps: int = 3) -> dict:
    """``estrip run`` of a shipped scene, cut to a few steps, as the JSON document it writes."""
    return json.loads(json.dumps(run_scene(short_scene(name, steps))))


@pytest.fixture(scope="module")
def crossing() -> dict:
    return short_result("crossing", 4)


def assert_same_doc(a, b, where: str = "") -> None:
    """Equal JSON documents, numbers to 1e-12 (a quaternion is normalised again on each parse)."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same_doc(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same_doc(x, y, f"{where}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-15), f"{where}: {a} != {b}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def check_one_line(exc: BaseException) -> str:
    assert isinstance(exc, ResultError), f"{type(exc).__name__}: {exc!r}"
    message = str(exc)
    assert message and "\n" not in message and len(message) <= 600, message
    return message


@pytest.mark.parametrize("name", sorted(shipped_scenes()))
def test_every_shipped_scene_result_replays_from_another_directory(tmp_path, name):
    doc = short_result(name)
    assert doc["scene"]["name"] == name
    path = tmp_path / "elsewhere" / f"{name}.result.json"  # not beside the scene: its files must still resolve
    path.parent.mkdir()
    path.write_text(json.dumps(doc))
    result = load_result(path)
    scene = short_scene(name)
    assert result.scene is not None
    assert_same_doc(result.scene.to_dict(), json.loads(json.dumps(scene.to_dict())))
    replay = ResultReplay(result)
    for k, step in enumerate(doc["steps"]):
        state = replay.state(k)
        np.testing.assert_array_equal(state.configurations, step["configurations"])
        np.testing.assert_array_equal(state.robot_q, step["robot_q"])
        assert state.status == step["status"] and state.valid == step["valid"]
        n = len(step["configurations"])
        assert state.connected.shape == (max(n - 1, 0),)
        assert state.joint_positions.shape[0] == n and len(state.bubbles.radius) >= n
        assert set(np.unique(state.bubbles.config)) == set(range(n))
        if step["valid"] and scene.execute_speed == 0:
            # Certified in the run, certified again in the same world (no insertion needed).
            assert state.connected.all(), f"step {k} was valid in the run"
        world = replay.obstacles(k)
        assert [o.name for o in world] == [o["name"] for o in step["obstacles"]]
        for o, recorded in zip(world, step["obstacles"], strict=True):
            np.testing.assert_allclose(o.position, recorded["position"])
            assert o.motion is None


def test_the_scene_of_a_result_names_files_absolutely():
    doc = short_result("workshop", 1)
    files = [o["file"] for o in doc["scene"]["obstacles"] if "file" in o]
    assert files and all(os.path.isabs(f) and os.path.isfile(f) for f in files)
    doc = short_result("so101_shelf", 1)
    assert os.path.isabs(doc["scene"]["robot"]["urdf"])
    assert_same_doc(parse_scene(doc["scene"], base_dir="/").to_dict(), doc["scene"])


def test_an_older_result_needs_its_scene_given_beside_it(tmp_path, crossing):
    old = {k: v for k, v in crossing.items() if k != "scene"}
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    result = load_result(path)
    assert result.scene is None and len(result.steps) == 4
    with pytest.raises(ResultError) as err:
        ResultReplay(result)
    assert "carries no scene" in check_one_line(err.value) and "--scene" in str(err.value)
    given = load_result(path, scene=load_scene(shipped_scenes()["crossing"]))
    assert ResultReplay(given).state(3).n_configs == len(crossing["steps"][3]["configurations"])
    with pytest.raises(ResultError) as err:  # a scene of another robot
        load_result(path, scene=load_scene(shipped_scenes()["ee_panda"]))
    assert "not the result's" in check_one_line(err.value)
    with pytest.raises(ResultError) as err:  # the right robot, other obstacles
        load_result(path, scene=load_scene(shipped_scenes()["cluttered"]))
    assert "obstacles" in check_one_line(err.value)


def test_a_plot_reads_the_steps_without_the_scene_or_the_robot(tmp_path):
    doc = short_result("workshop", 2)
    for o in doc["scene"]["obstacles"]:
        if "file" in o:
            o["file"] = str(tmp_path / "moved-away.stl")
    with pytest.raises(ResultError, match="moved-away"):
        parse_result(doc, base_dir=tmp_path)
    result = parse_result(doc, base_dir=tmp_path, read_scene=False)
    assert result.scene is None and len(result.steps) == 2
    assert result.times.shape == result.min_clearance.shape == result.update_ms.shape == (2,)


def _set(doc: dict, path: tuple, value) -> dict:
    doc = copy.deepcopy(doc)
    target = doc
    for k in path[:-1]:
        target = target[k]
    if value is KeyError:
        del target[path[-1]]
    elif isinstance(target, list) and path[-1] == len(target):
        target.append(value)
    else:
        target[path[-1]] = value
    return doc


MALFORMED = [
    (("steps",), [], "steps must be a non-empty list"),
    (("steps",), KeyError, "lacks 'steps'"),
    (("nq",), 8, "joint_names must be a list of 8"),
    (("nq",), True, "nq must be an integer"),
    (("robot",), 3, "robot must be a name"),
    (("steps", 1, "t"), 0.0, "must be later than"),
    (("steps", 0, "t"), math.nan, "steps[0].t must be finite"),
    (("steps", 0, "status"), "fine", "steps[0].status must be one of"),
    (("steps", 0, "valid"), "yes", "steps[0].valid must be true or false"),
    (("steps", 2, "configurations"), [[0.0] * 8], "steps[2].configurations must be a list of lists of 9"),
    (("steps", 2, "configurations"), [[0.0] * 9, [0.0] * 8], "steps[2].configurations must be"),
    (("steps", 2, "configurations"), [["0"] * 9], "steps[2].configurations must be"),
    (("steps", 2, "configurations"), [[1e300] * 9], "at most 1000 in magnitude"),
    (("steps", 2, "configurations"), [[10**400] * 9], "steps[2].configurations must be"),
    (("steps", 2, "configurations"), [], "steps[2].configurations must be"),
    (("steps", 2, "robot_q"), [0.0] * 3, "steps[2].robot_q must be a list of 9 numbers"),
    (("steps", 1, "obstacles"), [], "steps[1].obstacles lacks 'ball'"),
    (("steps", 1, "obstacles", 0, "name"), "rock", "steps[1].obstacles lacks 'ball'"),
    (("steps", 1, "obstacles", 1), {"name": "rock", "position": [0, 0, 0]}, "steps[1].obstacles has 'rock'"),
    (
        ("steps", 1, "obstacles", 1),
        {"name": "ball", "position": [0, 0, 0]},
        "steps[1].obstacles[1].name 'ball' repeats",
    ),
    (("steps", 1, "obstacles", 0, "position"), [0, 0], "steps[1].obstacles[0].position must be a list of 3"),
    (("steps", 1, "obstacles", 0, "wxyz"), [0, 0, 0, 0], "must not be zero"),
    (("steps", 1, "min_clearance"), "far", "steps[1].min_clearance must be a number"),
    (("steps", 1, "update_ms"), -1.0, "steps[1].update_ms must be >= 0"),
    (("steps", 1, "n_configs"), 0, "steps[1].n_configs must be a positive integer"),
    (("steps", 1), "step", "steps[1] must be an object"),
    (("summary",), [], "summary must be an object"),
    (("scene", "robot"), "r2d2", "scene: "),
    (("scene", "obstacles", 0, "radius"), -1.0, "scene: obstacles[0].radius"),
]


@pytest.mark.parametrize(("path", "value", "expected"), MALFORMED, ids=[m[2][:40] for m in MALFORMED])
def test_malformed_results_are_one_clear_error(crossing, path, value, expected):
    with pytest.raises(ResultError) as err:
        parse_result(_set(crossing, path, value), name="bad", base_dir=ROOT)
    message = check_one_line(err.value)
    assert message.startswith("bad: ") and expected in message, message


@pytest.mark.parametrize(
    "raw",
    [b"", b"\xff\xfe{}", b"[" * 100_000 + b"]" * 100_000, b'{"nq": 1' + b"0" * 5000 + b"}", b"3", b"{]"],
    ids=["empty", "not utf-8", "deep nesting", "5000 digits", "a number", "broken"],
)
def test_foreign_bytes_are_one_clear_error(raw):
    with pytest.raises(ResultError) as err:
        parse_result(decode_result(raw, "x.json"), name="x")
    check_one_line(err.value)


def test_a_scene_file_is_not_a_result():
    raw = shipped_scenes()["crossing"].read_bytes()
    with pytest.raises(ResultError) as err:
        parse_result(decode_result(raw, "crossing.json"), name="crossing")
    assert "lacks" in check_one_line(err.value)


def test_unreadable_and_huge_files_are_refused_unread(tmp_path, monkeypatch):
    for path, expected in ((tmp_path / "none.json", "No such file"), (tmp_path, "not a regular file")):
        with pytest.raises(ResultError, match=expected) as err:
            load_result(path)
        check_one_line(err.value)
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    with pytest.raises(ResultError, match="not a regular file"):  # would block reading
        load_result(fifo)
    huge = tmp_path / "huge.json"
    huge.write_bytes(b" " * 2000)
    monkeypatch.setattr("estrip_core.results.MAX_RESULT_BYTES", 1000)
    with pytest.raises(ResultError, match="larger than"):
        load_result(huge)
    assert MAX_RESULT_BYTES >= 64 * 2**20


def test_a_document_not_from_disk_names_only_shipped_environment_files(tmp_path):
    doc = short_result("workshop", 1)
    with pytest.raises(ResultError, match="only the shipped environments"):  # a path of this machine
        parse_result(_set(doc, ("scene", "obstacles", 0, "file"), "/etc/passwd"))
    secret = tmp_path / "table.stl.secret"
    shutil.copy(environments_dir() / "table.stl", secret)
    with pytest.raises(ResultError, match="only the shipped environments"):
        parse_result(_set(doc, ("scene", "obstacles", 0, "file"), str(secret)))
    # A shipped file by its name (from anywhere) is read from the shipped environments.
    result = parse_result(_set(doc, ("scene", "obstacles", 0, "file"), "C:\\Users\\me\\table.stl"))
    table = next(
        o for o in result.scene.obstacles if o.shape == "mesh" and o.name == doc["scene"]["obstacles"][0]["name"]
    )
    assert Path(table.geometry.source) == environments_dir() / "table.stl"
    robot = short_result("so101_shelf", 1)
    with pytest.raises(ResultError, match="cannot name a robot's files"):
        parse_result(robot)


def test_statuses_and_infinite_clearance_read_back(crossing):
    doc = _set(crossing, ("steps", 1, "status"), "replanning")
    doc = _set(doc, ("steps", 1, "min_clearance"), None)
    result = parse_result(doc)
    assert result.steps[1].status is Status.REPLANNING and math.isinf(result.steps[1].min_clearance)


def test_shipped_replays_are_runs_of_the_shipped_scenes():
    replays = shipped_results()
    assert {"crossing", "execute_moving", "blocked_corridor", "workshop"} <= set(replays)
    total = sum(p.stat().st_size for p in replays.values())
    assert total < 600 * 1024, f"shipped replays take {total / 1024:.0f} kB"
    for name, path in replays.items():
        result = load_result(path)
        scene = load_scene(shipped_scenes()[name])
        assert result.scene is not None
        # Rebuild it (python static/build_replays.py) when its scene changes.
        assert_same_doc(result.scene.to_dict(), scene.to_dict(), name)
        replay = ResultReplay(result)
        assert replay.state(len(replay) - 1).n_configs >= 1
        assert len(result.steps) >= 30


def test_warm_kernels_loads_the_displays_kernels_too(monkeypatch):
    """What a Docker image compiles at build time (``warm_kernels``) includes the kernels the
    display uses and a headless run does not (the bubbles are computed when first read): the
    image check found the app compiling them in a container otherwise."""
    from estrip_core import hulls
    from estrip_core.runner import warm_kernels
    from estrip_core.scene import shipped_scenes

    drawn = []
    bubbles = hulls._bubbles
    monkeypatch.setattr(hulls, "_bubbles", lambda *a: drawn.append(1) or bubbles(*a))
    warm_kernels(steps=1)
    assert len(drawn) >= len(shipped_scenes())  # one state's bubbles per scene at least
    assert hulls._bubbles_kernel.signatures  # compiled, or loaded from the cache
