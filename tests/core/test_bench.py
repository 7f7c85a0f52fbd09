"""``estrip bench`` smoke test: the smallest case runs and the JSON has the documented fields."""

from __future__ import annotations

import json
import resource

from estrip_core.cli import main

FIELDS = {
    "name": str,
    "robot": str,
    "mode": str,
    "n_configs": int,
    "n_obstacles": int,
    "updates_per_s": float,
    "update_ms_median": float,
    "update_ms_p99": float,
    "floor_ms": float,
    "ratio_to_floor": float,
    "peak_rss_mb": float,
}


def test_bench_quick_json(capsys):
    assert main(["bench", "--quick", "--json", "--updates", "20"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["paper_rate_hz"] == [10.0, 15.0]
    (row,) = doc["cases"]
    for key, kind in FIELDS.items():
        assert isinstance(row[key], kind), (key, row[key])
    assert row["robot"] == "mobile_ur5" and row["mode"] == "free"
    assert row["n_configs"] == 16 and row["n_obstacles"] == 4
    assert row["floor_ms"] > 0 and row["update_ms_median"] > 0
    assert abs(row["ratio_to_floor"] - row["update_ms_median"] / row["floor_ms"]) < 0.01 * row["ratio_to_floor"] + 0.01
    assert abs(row["updates_per_s"] - 1e3 / row["update_ms_median"]) < 1.0
    assert row["update_ms_p99"] >= row["update_ms_median"]
    # The process's peak RSS at the end of the case (here the test process's, whatever ran before).
    peak_now = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    assert 50 < row["peak_rss_mb"] <= peak_now + 0.1


def test_bench_unknown_case_is_a_clear_error(capsys):
    assert main(["bench", "--case", "nosuch"]) == 2
    assert "unknown case" in capsys.readouterr().err


def test_reaction_benchmark_runs_and_every_checked_frame_is_certified_and_free(tmp_path):
    """``bench/reaction.py`` as the README runs it, on one layout and a few frames (no OMPL): the
    recovery and every frame are certified, the judge finds no collision, the JSON has its rows."""
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "reaction.json"
    script = Path(__file__).resolve().parents[2] / "bench" / "reaction.py"
    args = ["--layouts", "1", "--frames", "4", "--ompl-every", "0", "--check-every", "1", "--json", str(out)]
    run = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    (row,) = json.loads(out.read_text())
    est = row["estrip"]
    assert est["recovery"]["certified"] and est["recovery"]["updates"] >= 1
    assert est["frames_uncertified"] == 0 and est["checked"] == 4 and est["colliding"] == 0
    assert est["frames_ends_colliding"] == 0
    assert est["reaction_ms_median"] > 0 and est["configs_max"] >= 24
    # Issue 13's yardstick, timed in the same run beside the layout, and the closing summary.
    assert row["reference_ms"] > 0
    summary = json.loads(run.stdout.strip().splitlines()[-1])["summary"]
    assert summary["layouts"] == 1 and summary["reference_ms"] == row["reference_ms"]
    assert summary["ratio_median"] == round(est["reaction_ms_median"] / row["reference_ms"], 2)


def test_reaction_summary_takes_each_layouts_ratio_to_its_own_reference():
    """The summary's ratios are the medians of per-layout ratios (each layout against the
    reference update timed beside it), not a ratio of medians taken minutes apart; layouts
    without a timed frame count in the recovery only."""
    from bench.reaction import summary

    def row(median, p90, ref, recovery):
        est = {"reaction_ms_median": median, "reaction_ms_p90": p90, "recovery": {"ms": recovery}}
        est |= {"configs_mean": 30.0, "frames_uncertified": 0, "colliding": 0, "checked": 2}
        return {"estrip": est, "reference_ms": ref}

    rows = [row(2.0, 4.0, 1.0, 40.0), row(3.0, 9.0, 2.0, 60.0), row(10.0, 30.0, 1.0, 45.0), row(None, None, 1.0, 70.0)]
    s = summary(rows)
    assert s["layouts"] == 3 and s["ratio_median"] == 2.0 and s["ratio_p90"] == 4.5  # of (2, 1.5, 10) and (4, 4.5, 30)
    assert s["reaction_ms_median"] == 3.0 and s["reference_ms"] == 1.0
    assert s["recovery_ms_median"] == 52.5 and s["recovery_within_50_ms"] == 2 and s["colliding"] == "0 of 8"


def test_reaction_benchmark_sets_apart_the_frames_whose_start_collides(panda):
    """A descending sphere that sits on the robot's hand at its start: no certified strip exists
    in those frames, so they count neither in the reaction nor among the uncertified frames
    (the strip is reported invalid there, never certified)."""
    import sys
    from pathlib import Path

    import numpy as np
    import pinocchio as pin

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from bench.reaction import Layout, make_layout, run_estrip
    from estrip_core import Obstacle

    layout = make_layout(panda, np.random.default_rng(0))
    data = panda.model.createData()
    pin.framesForwardKinematics(panda.model, data, layout.start)
    hand = data.oMf[panda.model.getFrameId("panda_hand")].translation
    ball = Obstacle(name="falling", shape="sphere", radius=0.2, position=hand)  # 3 frames of 1 cm: still on it
    est = run_estrip(panda, Layout(layout.start, layout.goal, layout.spheres, ball), 3, 5, 1)
    assert est["frames_ends_colliding"] == 3
    assert est["frames_uncertified"] == 0 and est["colliding"] == 0 and est["checked"] == 0
    assert est["reaction_ms_median"] is None and est["recovery"]["certified"] is False


def test_reaction_benchmark_sets_apart_the_frames_that_have_no_path(panda):
    """A layout whose descending sphere comes to rest on the shoulder (frame 142 of the fifth
    layout of seed 0): the start and goal are free, but the shoulder's link touches the sphere a
    few hundredths of a radian round the turn to the goal, so no path exists (the judge, real
    meshes): the frame is set apart, neither timed nor counted as uncertified; one frame later
    (the sphere 1 cm lower) a path exists and the proof finds none."""
    import sys
    from pathlib import Path

    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from bench.reaction import Layout, make_layout, no_path, run_estrip
    from tests.core.judge import Judge

    rng = np.random.default_rng(0)
    layouts = [make_layout(panda, rng) for _ in range(5)]
    layout = layouts[4]
    for frame, expected in ((142, True), (143, False)):
        judge = Judge(panda, layout.world(frame))
        assert not (judge.collides(layout.start) or judge.collides(layout.goal))
        assert no_path(panda, judge, layout.start, layout.goal) is expected
    # The frames from 142 on, as a layout whose first frame is 142's world.
    resting = layout.falling.moved(layout.world(142)[-1].position)
    est = run_estrip(panda, Layout(layout.start, layout.goal, layout.spheres, resting), 1, 5, 1)
    assert est["frames_no_path"] == 1 and est["frames_uncertified"] == 0 and est["colliding"] == 0
    assert est["recovery"]["certified"] is False
