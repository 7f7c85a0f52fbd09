"""Scene files and the ``estrip`` command: shipped presets, malformed input, results, progress."""

import json
import os
import pty
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from estrip_core import SceneError, load_scene, parse_scene
from estrip_core.scene import shipped_scenes

GOOD = {
    "robot": "mobile_ur5",
    "path": [[0, 0, 0, 0, -1.2, 1.5, -0.3, 1.57, 0], [3, 0, 0, 0, -1.2, 1.5, -0.3, 1.57, 0]],
    "n_configs": 8,
    "obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.2, "position": [1.5, 1.5, 0.8]}],
    "duration": 0.1,
    "dt": 0.02,
    "updates_per_step": 2,
}


def _estrip(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "estrip_core", *args], capture_output=True, text=True, cwd=cwd)


def test_shipped_scenes_parse_and_round_trip():
    scenes = shipped_scenes()
    assert {"crossing", "cluttered", "arm_only"} <= set(scenes)
    for path in scenes.values():
        scene = load_scene(path)
        again = parse_scene(json.loads(json.dumps(scene.to_dict())), base_dir=path.parent)
        np.testing.assert_array_equal(again.path, scene.path)
        assert again.params == scene.params and len(again.obstacles) == len(scene.obstacles)
    crossing = load_scene(scenes["crossing"])
    assert crossing.robot == "mobile_ur5" and crossing.path.shape == (2, 9)
    assert crossing.path[1, 0] - crossing.path[0, 0] == 3.0  # the base translates 3 m
    np.testing.assert_array_equal(crossing.path[0, 3:], crossing.path[1, 3:])  # arm held
    assert any(o.shape == "box" for o in load_scene(scenes["cluttered"]).obstacles)
    assert any(o.shape == "sphere" for o in load_scene(scenes["cluttered"]).obstacles)
    assert load_scene(scenes["arm_only"]).robot in ("ur5", "panda")


def _with(**changes):
    d = json.loads(json.dumps(GOOD))
    d.update(changes)
    return d


def _obstacle(**changes):
    o = dict(GOOD["obstacles"][0])
    o.update(changes)
    return _with(obstacles=[o])


MALFORMED = {
    "unknown key": (_with(colour="red"), "colour"),
    "unknown obstacle key": (_obstacle(mass=3), "mass"),
    "wrong type": (_with(n_configs="many"), "n_configs"),
    "wrong joint count": (_with(path=[[0, 0, 0], [1, 0, 0]]), "path[0]"),
    "NaN": (_obstacle(position=[1.0, float("nan"), 0.5]), "position"),
    "negative radius": (_obstacle(radius=-0.2), "radius"),
    "unknown robot": (_with(robot="r2d2"), "r2d2"),
    "bad shape": (_obstacle(shape="torus"), "shape"),
    "joint limit": (_with(path=[[0, 0, 0, 0, -1.2, 9.0, -0.3, 1.57, 0], GOOD["path"][1]]), "elbow_joint"),
    "NaN gain": (_with(gains={"k_c": float("nan")}), "k_c"),
    "negative gain": (_with(gains={"d0": -1.0}), "d0"),
    "unknown gain": (_with(gains={"k_z": 1.0}), "k_z"),
    "duplicate names": (_with(obstacles=[GOOD["obstacles"][0], GOOD["obstacles"][0]]), "ball"),
    "replan slice of 3 s": (_with(gains={"replan_slice": 3.0}), "replan_slice must be at most 0.1 s"),
    "replan budget of a day": (_with(gains={"replan_budget": 86400}), "replan_budget must be at most 300 s"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_scene_is_one_clear_line_and_exit_2(case, tmp_path):
    data, needle = MALFORMED[case]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data, allow_nan=True))
    with pytest.raises(SceneError, match=None) as err:
        load_scene(path)
    assert needle in str(err.value)
    out = _estrip("run", str(path), "--out", str(tmp_path / "r.json"))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in out.stderr
    assert not (tmp_path / "r.json").exists()


def test_not_json_and_missing_file(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text("{ not json")
    for target in (str(bad), str(tmp_path / "missing.json")):
        out = _estrip("run", target)
        assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr


def test_run_writes_the_result_format(tmp_path):
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps(GOOD))
    out = _estrip("run", str(scene), "--out", str(tmp_path / "r.json"))
    assert out.returncode == 0, out.stderr
    assert len(out.stdout.strip().splitlines()) == 1 and "updates/s" in out.stdout
    assert out.stderr == ""  # no progress bar when stderr is not a terminal
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["robot"] == "mobile_ur5" and res["nq"] == 9 and res["joint_names"][0] == "base_x"
    assert len(res["steps"]) == 5
    step = res["steps"][0]
    for key in (
        "t",
        "status",
        "valid",
        "configurations",
        "robot_q",
        "obstacles",
        "min_clearance",
        "n_configs",
        "update_ms",
        "task_error",
    ):
        assert key in step
    assert step["status"] == "valid" and step["valid"] is True and step["task_error"] is None
    assert len(step["configurations"]) == step["n_configs"] and all(len(q) == 9 for q in step["configurations"])
    assert step["obstacles"][0]["name"] == "ball" and len(step["obstacles"][0]["wxyz"]) == 4
    summary = res["summary"]
    assert summary["updates"] == 10 and summary["steps"] == 5 and summary["valid_fraction"] == 1.0
    for key in ("update_ms_median", "updates_per_s", "min_clearance", "insertions", "removals", "replans"):
        assert key in summary


def test_progress_bar_on_a_terminal(tmp_path):
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps(GOOD))
    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "estrip_core", "run", str(scene)], stdout=subprocess.PIPE, stderr=slave
    )
    os.close(slave)
    proc.wait(timeout=120)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert proc.returncode == 0
    assert b"5/5 steps" in b"".join(chunks)


def test_task_modes_and_execution_are_accepted():
    scene = parse_scene(_with(task={"mode": "end_effector", "frame": "tool0"}, execute={"speed": 0.5}))
    assert scene.task.mode == "end_effector" and scene.execute_speed == 0.5
    assert parse_scene(_with(task={"mode": "base", "posture": "nominal"})).task.posture == "nominal"


@pytest.mark.parametrize(
    ("task", "key"),
    [
        ({"mode": "walk"}, "task.mode"),
        ({"mode": "end_effector", "frame": "no_such_frame"}, "task.frame"),
        ({"mode": "end_effector", "frame": 3}, "task.frame"),
        ({"mode": "free", "frame": "tool0"}, "task.frame"),
        ({"mode": "end_effector", "posture": [0.0] * 8}, "task.posture"),
        ({"mode": "end_effector", "posture": [float("nan")] * 9}, "task.posture"),
        ({"mode": "end_effector", "posture": "slouch"}, "task.posture"),
        ({"mode": "end_effector", "weight": 1}, "weight"),
    ],
)
def test_bad_task_names_the_key(task, key):
    with pytest.raises(SceneError, match=key.replace(".", r"\.")):
        parse_scene(_with(task=task))


def test_base_mode_needs_a_mobile_robot():
    arm = {**GOOD, "robot": "ur5", "path": [[0, -1.2, 1.5, -0.3, 1.57, 0], [1, -1.2, 1.5, -0.3, 1.57, 0]]}
    with pytest.raises(SceneError, match="base"):
        parse_scene({**arm, "task": {"mode": "base"}})


def test_bad_task_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_with(task={"mode": "end_effector", "frame": "nope"})))
    out = _estrip("run", str(bad))
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1 and "task.frame" in out.stderr


def test_importing_the_library_does_not_import_viser():
    code = "import sys, estrip_core; estrip_core.load_robot('ur5'); print('viser' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_readme_quick_start_names_real_commands():
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    assert "estrip run static/scenes/crossing.json" in readme


def test_a_result_write_that_fails_midway_leaves_the_old_file_whole(tmp_path, monkeypatch):
    """The result goes to a temporary file that replaces the old one: a write that dies
    part-way (here: the disk fills after 100 bytes) keeps the previous result intact."""
    import builtins

    from estrip_core import cli
    from estrip_core.errors import EstripError

    target = tmp_path / "r.json"
    target.write_text('{"previous": true}')
    real_open = builtins.open

    class FullDisk:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, text):
            self.f.write(text[:100])
            raise OSError(28, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.f, name)

    def failing_open(path, mode="r", *args, **kwargs):
        f = real_open(path, mode, *args, **kwargs)
        return FullDisk(f) if "w" in mode else f

    monkeypatch.setattr(builtins, "open", failing_open)
    with pytest.raises(EstripError, match="No space left"):
        cli.write_atomically(target, json.dumps({"steps": list(range(1000))}))
    monkeypatch.undo()
    assert json.loads(target.read_text()) == {"previous": True}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]  # no temporary file left behind
    cli.write_atomically(target, '{"new": 1}')
    assert json.loads(target.read_text()) == {"new": 1} and [p.name for p in tmp_path.iterdir()] == ["r.json"]
