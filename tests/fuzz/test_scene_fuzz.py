"""Bad scene files, fuzzed: every input parses into a runnable Scene or is one clear SceneError.

The inputs start from the shipped scenes and are mutated (keys deleted, values replaced by NaN,
infinities, huge or negative numbers, wrong types, wrong-length vectors, unknown keys and robot
names, deep nesting), or are raw bytes (truncated JSON, non-UTF-8 bytes, deep nesting, huge
files). ``estrip run`` is then fuzzed in-process (many examples) and as a real subprocess (few).
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from hypothesis import assume, event, given
from hypothesis import strategies as st

from estrip_core import EstripError, SceneError, load_scene, parse_scene, run_scene
from estrip_core.cli import main as estrip_main
from estrip_core.scene import MAX_SCENE_BYTES, shipped_scenes, shipped_scenes_dir

from .conftest import fuzz_settings

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = {name: path.read_text() for name, path in shipped_scenes().items()}
BASES = {name: json.loads(text) for name, text in SHIPPED.items()}
ROBOTS_SHIPPED = sorted({d.get("robot", "mobile_ur5") for d in BASES.values() if not isinstance(d.get("robot"), dict)})
#: Where the mutated shipped scenes' files (meshes, point clouds: ../environments/...) resolve.
SCENES_DIR = shipped_scenes_dir()

#: Values a scene file may hold where it should not.
NASTY = [
    math.nan,
    math.inf,
    -math.inf,
    1e300,
    -1e300,
    1e-320,
    0,
    0.0,
    -0.0,
    -1,
    -1.5,
    2**63,
    10**30,
    10**400,
    -(10**400),
    True,
    False,
    None,
    "",
    "x",
    "nan",
    "1.0",
    "a\nb",
    "é" * 3,
    [],
    {},
    [1, 2],
    [[1]],
    [None],
    {"a": 1},
    [math.nan] * 3,
    [1.0] * 1000,
    "x" * 5000,
]

json_leaf = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
)
json_value = st.recursive(
    json_leaf,
    lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=6), inner, max_size=4)),
    max_leaves=12,
)
bad_value = st.one_of(st.sampled_from(NASTY), json_value)


def _paths(doc: Any) -> list[tuple]:
    """Every position in a JSON document, as a key path (the root is ``()``); iterative (deep nests)."""
    out, todo = [], [((), doc)]
    while todo:
        prefix, node = todo.pop()
        out.append(prefix)
        if isinstance(node, dict):
            todo += [((*prefix, k), v) for k, v in node.items()]
        elif isinstance(node, list):
            todo += [((*prefix, i), v) for i, v in enumerate(node)]
    return sorted(out, key=lambda p: (len(p), repr(p)))


def _get(doc: Any, path: tuple) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def _nest(value: Any, depth: int) -> Any:
    for _ in range(depth):
        value = [value]
    return value


@st.composite
def mutation(draw, doc: Any) -> Any:
    """One mutation of ``doc`` (in place); returns the document (the root may be replaced)."""
    paths = _paths(doc)
    inner = [p for p in paths if p]
    kind = draw(
        st.sampled_from(["replace", "replace", "replace", "delete", "unknown_key", "resize", "robot", "nest", "scale"])
    )
    if kind == "replace":
        path = draw(st.sampled_from(paths))
        value = copy.deepcopy(draw(bad_value))  # NASTY holds shared lists: never mutate them
        if not path:
            return value
        _get(doc, path[:-1])[path[-1]] = value
    elif kind == "delete" and inner:
        path = draw(st.sampled_from(inner))
        del _get(doc, path[:-1])[path[-1]]
    elif kind == "unknown_key":
        dicts = [p for p in paths if isinstance(_get(doc, p), dict)]
        if dicts:
            target = _get(doc, draw(st.sampled_from(dicts)))
            target[draw(st.text(min_size=1, max_size=10))] = copy.deepcopy(draw(json_value))
    elif kind == "resize":
        lists = [p for p in paths if isinstance(_get(doc, p), list) and _get(doc, p)]
        if lists:
            target = _get(doc, draw(st.sampled_from(lists)))
            n = draw(st.integers(0, len(target) + 3))
            if n <= len(target):
                del target[n:]
            else:
                target.extend(copy.deepcopy(target[-1]) for _ in range(n - len(target)))
    elif kind == "robot" and isinstance(doc, dict):
        doc["robot"] = draw(
            st.one_of(st.sampled_from([*ROBOTS_SHIPPED, "r2d2", "UR5", "ur3", "../../etc/passwd", ""]), st.text())
        )
    elif kind == "nest" and inner:
        path = draw(st.sampled_from(inner))
        parent = _get(doc, path[:-1])
        parent[path[-1]] = _nest(parent[path[-1]], draw(st.integers(1, 60)))
    elif kind == "scale":
        numbers = [p for p in inner if isinstance(_get(doc, p), (int, float)) and not isinstance(_get(doc, p), bool)]
        if numbers:
            path = draw(st.sampled_from(numbers))
            factor = draw(st.sampled_from([-1, 0, 1e-9, 1e9, 1e300, 2**64]))
            parent = _get(doc, path[:-1])
            parent[path[-1]] = parent[path[-1]] * factor
    return doc


@st.composite
def mutated_scene(draw) -> Any:
    doc = copy.deepcopy(BASES[draw(st.sampled_from(sorted(BASES)))])
    for _ in range(draw(st.integers(1, 3))):
        doc = draw(mutation(doc))
    return doc


def check_error(exc: BaseException) -> str:
    """A user-facing error: a SceneError with one short, non-empty line."""
    assert isinstance(exc, SceneError), f"{type(exc).__name__} instead of SceneError: {exc!r}"
    message = str(exc)
    assert message and "\n" not in message and len(message) <= 600, f"not one clear line: {message[:800]!r}"
    return message


def check_runnable(scene) -> None:
    """A parsed scene runs a few steps without an exception and gives a strict-JSON result."""
    short = replace(scene, duration=min(scene.duration, 3 * scene.dt), updates_per_step=min(scene.updates_per_step, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # an overflow or NaN in the numbers is a finding
        result = run_scene(short)
    json.dumps(result, allow_nan=False)
    assert result["summary"]["steps"] >= 1
    for step in result["steps"]:  # "valid" is never claimed on a clearance that is not a number
        assert not (step["valid"] and scene.obstacles and step["min_clearance"] is None), step["status"]


def check_parse(load) -> None:
    t = time.monotonic()
    try:
        scene = load()
    except Exception as exc:  # noqa: BLE001 - the type is what is checked
        event("refused: " + check_error(exc).split(" ")[0])
        return
    finally:
        assert time.monotonic() - t < 10.0, "parsing took too long"
    event("parsed and ran")
    check_runnable(scene)


# -- in-process: parse_scene and load_scene ----------------------------------------------------
@fuzz_settings(150)
@given(mutated_scene())
def test_mutated_scene_dicts_parse_or_fail_clearly(doc):
    check_parse(lambda: parse_scene(doc, base_dir=SCENES_DIR))


@st.composite
def perturbed_scene(draw) -> Any:
    """A shipped scene with some numbers replaced by others of plausible type: more of these parse
    (and then must run) than of the wild mutations above."""
    doc = copy.deepcopy(BASES[draw(st.sampled_from(sorted(BASES)))])
    numbers = [p for p in _paths(doc) if isinstance(_get(doc, p), (int, float)) and not isinstance(_get(doc, p), bool)]
    for path in draw(st.lists(st.sampled_from(numbers), min_size=1, max_size=4)):
        old = _get(doc, path)
        if isinstance(old, int):
            new = draw(st.one_of(st.integers(-2, 300), st.sampled_from([0, 1, 2, 4096, 4097, 10**7])))
        else:
            new = draw(
                st.one_of(
                    st.floats(-1e4, 1e4),
                    st.sampled_from([0.0, 1e-300, 5e-324, 1e-9, 999.0, 1000.0, 1001.0, 1e6, 1.0000001e6]),
                )
            )
        _get(doc, path[:-1])[path[-1]] = new
    return doc


@fuzz_settings(60)
@given(perturbed_scene())
def test_perturbed_numbers_parse_and_run_or_fail_clearly(doc):
    check_parse(lambda: parse_scene(doc, base_dir=SCENES_DIR))


@fuzz_settings(40)
@given(st.sampled_from(sorted(SHIPPED)), st.data())
def test_truncated_and_byte_mutated_files_load_or_fail_clearly(tmp_path_factory, name, data):
    raw = SHIPPED[name].encode()
    how = data.draw(st.sampled_from(["truncate", "bytes", "splice"]))
    if how == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    elif how == "bytes":
        for _ in range(data.draw(st.integers(1, 4))):
            i = data.draw(st.integers(0, len(raw)))
            raw = raw[:i] + data.draw(st.binary(min_size=1, max_size=4)) + raw[i + 1 :]
    else:
        i = data.draw(st.integers(0, len(raw)))
        raw = raw[:i] + data.draw(st.sampled_from([b"\xff\xfe", b"\x00", b"NaN", b"1e999", b"[[[[", b"}}", b"\xc3("]))
        raw += raw[i:]
    path = tmp_path_factory.mktemp("scene") / "bad.json"
    path.write_bytes(raw)
    check_parse(lambda: load_scene(path))


@fuzz_settings(30)
@given(st.binary(max_size=300))
def test_random_bytes_fail_clearly(tmp_path_factory, raw):
    path = tmp_path_factory.mktemp("scene") / "noise.json"
    path.write_bytes(raw)
    check_parse(lambda: load_scene(path))


SPECIAL_FILES = {
    "deep nesting": b"[" * 100_000 + b"]" * 100_000,
    "deep nesting in a key": b'{"path": ' + b"[" * 50_000 + b"]" * 50_000 + b"}",
    "deep objects": b'{"a":' * 50_000 + b"1" + b"}" * 50_000,
    "non-UTF-8": b'{"robot": "\xff\xfe", "path": []}',
    "latin-1 name": '{"name": "café"}'.encode("latin-1"),
    "UTF-8 BOM": b'\xef\xbb\xbf{"robot": "mobile_ur5"}',
    "a 5000-digit integer": b'{"duration": 1' + b"0" * 5000 + b"}",
    "a 400-digit integer": b'{"n_configs": 1' + b"0" * 400 + b"}",
    "1e999": b'{"duration": 1e999}',
    "NaN literal": b'{"dt": NaN}',
    "empty": b"",
    "whitespace": b" \n\t ",
    "NUL bytes": b"\x00" * 64,
    "a number": b"3",
    "a string": b'"crossing"',
}


@pytest.mark.parametrize("case", sorted(SPECIAL_FILES))
def test_special_files_fail_clearly(tmp_path, case):
    path = tmp_path / "bad.json"
    path.write_bytes(SPECIAL_FILES[case])
    with pytest.raises(SceneError) as err:
        load_scene(path)
    check_error(err.value)


def test_a_huge_file_is_refused_without_reading_it_all(tmp_path):
    path = tmp_path / "huge.json"
    with path.open("wb") as f:  # valid JSON, just too big: a scene with a 20 MB description
        f.write(b'{"description": "')
        f.write(b"x" * (MAX_SCENE_BYTES + 1))
        f.write(b'"}')
    t = time.monotonic()
    with pytest.raises(SceneError, match="larger than") as err:
        load_scene(path)
    check_error(err.value)
    assert time.monotonic() - t < 5


def test_a_device_that_never_ends_is_refused(tmp_path):
    with pytest.raises(SceneError, match="larger than") as err:
        load_scene("/dev/zero")
    check_error(err.value)


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"duration": 1e300, "dt": 1e-300}, "duration"),  # was an OverflowError inside the run
        ({"duration": 1e9, "dt": 1e-3}, "duration"),
        ({"updates_per_step": 10**12}, "updates_per_step"),
        ({"n_configs": 10**400}, "n_configs"),  # was accepted; the strip then could not be built
        ({"n_configs": 10**6}, "n_configs"),
        ({"gains": {"max_configs": 10**9}}, "max_configs"),
        ({"duration": 10**400}, "duration"),  # was an OverflowError from math.isfinite
        ({"execute": {"speed": -(10**400)}}, "execute.speed"),
    ],
)
def test_absurd_sizes_are_errors_naming_the_key(changes, needle):
    doc = {**copy.deepcopy(BASES["crossing"]), **changes}
    with pytest.raises(SceneError, match=needle) as err:
        parse_scene(doc)
    check_error(err.value)


# -- the estrip command -------------------------------------------------------------------------
def _good_scene() -> dict:
    doc = copy.deepcopy(BASES["crossing"])
    doc.update(duration=0.04, dt=0.02, updates_per_step=1, n_configs=8)
    return doc


@pytest.fixture(scope="module")
def good_result(tmp_path_factory) -> tuple[Path, bytes]:
    """A result file written by a good run: bad runs must leave it as it is."""
    d = tmp_path_factory.mktemp("cli")
    scene = d / "good.json"
    scene.write_text(json.dumps(_good_scene()))
    out = d / "result.json"
    assert estrip_main(["run", str(scene), "--out", str(out)]) == 0
    data = out.read_bytes()
    assert json.loads(data)["summary"]["steps"] == 2
    return out, data


def _bad_file(doc: Any) -> bytes:
    return json.dumps(doc, allow_nan=True).encode()


def _rejected(doc: Any) -> bool:
    try:
        parse_scene(doc)
    except SceneError:
        return True
    return False


@fuzz_settings(40)
@given(mutated_scene())
def test_estrip_run_in_process_on_bad_scenes(tmp_path_factory, capsys, good_result, doc):
    assume(_rejected(doc))
    out, before = good_result
    path = tmp_path_factory.mktemp("bad") / "bad.json"
    path.write_bytes(_bad_file(doc))
    capsys.readouterr()
    code = estrip_main(["run", str(path), "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("estrip: error: "), captured.err
    assert captured.out == ""
    assert out.read_bytes() == before  # the last good result is kept


def _estrip_process(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "estrip_core", *args], capture_output=True, text=True, cwd=ROOT, timeout=120
    )


@fuzz_settings(4)
@given(mutated_scene())
def test_estrip_run_subprocess_on_bad_scenes(tmp_path_factory, good_result, doc):
    assume(_rejected(doc))
    out, before = good_result
    path = tmp_path_factory.mktemp("bad") / "bad.json"
    path.write_bytes(_bad_file(doc))
    proc = _estrip_process("run", str(path), "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert out.read_bytes() == before


@pytest.mark.parametrize("case", ["deep nesting", "non-UTF-8", "a 5000-digit integer"])
def test_estrip_run_subprocess_on_bad_bytes(tmp_path, good_result, case):
    out, before = good_result
    path = tmp_path / "bad.json"
    path.write_bytes(SPECIAL_FILES[case])
    proc = _estrip_process("run", str(path), "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert out.read_bytes() == before


# -- the app's loader ---------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["truncated", "unknown robot", "deep nesting"])
def test_estrip_app_with_a_bad_scene_exits_2_with_one_line(tmp_path, case):
    path = tmp_path / "bad.json"
    if case == "truncated":
        path.write_text(SHIPPED["crossing"][:100])
    elif case == "unknown robot":
        path.write_text(json.dumps({**BASES["crossing"], "robot": "r2d2"}))
    else:
        path.write_bytes(SPECIAL_FILES["deep nesting"])
    proc = subprocess.run(
        [sys.executable, "-m", "estrip_app.main", "--port", "0", "--scene", str(path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("estrip-app: ") and "Traceback" not in proc.stderr, proc.stderr
    assert "open http" not in proc.stdout  # it never served


def test_a_run_error_after_parsing_is_still_one_line(tmp_path, good_result, monkeypatch, capsys):
    """An EstripError raised by the run itself (not the parser) is reported the same way."""
    import estrip_core.runner as runner

    def broken(*args, **kwargs):
        raise EstripError("the strip could not be built")

    monkeypatch.setattr(runner, "run_scene", broken)
    out, before = good_result
    scene = tmp_path / "good.json"
    scene.write_text(json.dumps(_good_scene()))
    assert estrip_main(["run", str(scene), "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0
    assert out.read_bytes() == before
