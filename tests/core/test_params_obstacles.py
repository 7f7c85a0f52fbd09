"""Parameter validation and obstacle descriptions."""

import math

import numpy as np
import pytest

from estrip_core import Obstacle, ObstacleSet, ParameterError, SceneError, StripParams
from estrip_core.obstacles import wxyz_to_matrix
from estrip_core.params import MAX_REPLAN_BUDGET, MAX_REPLAN_SLICE, TIME_LIMITS


@pytest.mark.parametrize(
    "change",
    [
        {"k_c": math.nan},
        {"k_r": math.inf},
        {"d0": 0.0},
        {"step": -1.0},
        {"max_step": "fast"},
        {"min_configs": 1},
        {"max_configs": 2.5},
        {"removal_delay": True},
        {"min_configs": 50, "max_configs": 10},
        {"k_posture": math.nan},
        {"k_posture": -0.1},
        {"k_task": 1.5},
        {"task_ramp": 0.0},
        {"task_suspend": 0.3, "task_resume": 0.2},
        {"task_yield": 0.5},
        {"replan_after": -1},
        {"replan_slice": 0.0},
        {"replan_budget": math.inf},
    ],
)
def test_bad_parameters_are_rejected_with_the_field_name(change):
    with pytest.raises(ParameterError) as err:
        StripParams(**change)
    assert any(name in str(err.value) for name in change)


@pytest.mark.parametrize("name", sorted(TIME_LIMITS))
def test_time_like_gains_are_capped_so_no_update_blocks_long(name):
    """A strip update waits for its planner slice: 3 s each once made one update take 3 s."""
    limit = TIME_LIMITS[name]
    assert getattr(StripParams(**{name: limit}), name) == limit  # the cap itself is allowed
    for value in (limit * 1.01, 3.0 if name == "replan_slice" else 3000.0, 1e6):
        with pytest.raises(ParameterError, match=rf"^{name} must be at most {limit:g} s, got "):
            StripParams(**{name: value})
        with pytest.raises(ParameterError, match=name):
            StripParams().replace(**{name: value})  # the app's path (Inbox.set_param) too


def test_the_slice_cap_is_a_fraction_of_a_second():
    assert MAX_REPLAN_SLICE <= 0.1 and StripParams().replan_slice <= MAX_REPLAN_SLICE
    assert StripParams().replan_budget <= MAX_REPLAN_BUDGET


def test_replace_validates_and_rejects_unknown_names():
    p = StripParams()
    assert p.replace(k_c=2.0).k_c == 2.0 and p.k_c == 1.0
    with pytest.raises(ParameterError, match="k_x"):
        p.replace(k_x=1.0)
    with pytest.raises(ParameterError, match="d0"):
        p.replace(d0=math.nan)


def test_keyframed_motion_interpolates_and_holds():
    o = Obstacle(
        name="ball",
        shape="sphere",
        radius=0.1,
        position=np.zeros(3),
        motion=np.array([[1.0, 0, 0, 0], [3.0, 2.0, 0, 0]]),
    )
    np.testing.assert_allclose(o.position_at(0.0), [0, 0, 0])  # held before the first keyframe
    np.testing.assert_allclose(o.position_at(2.0), [1.0, 0, 0])
    np.testing.assert_allclose(o.position_at(10.0), [2.0, 0, 0])  # and after the last
    world = ObstacleSet.from_obstacles([o], t=2.0)
    np.testing.assert_allclose(world.centre[0], [1.0, 0, 0])
    with pytest.raises(ValueError):
        world.centre[0, 0] = 5.0  # worlds are read-only snapshots


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"shape": "torus"}, "shape"),
        ({"shape": "sphere", "radius": -1.0}, "radius"),
        ({"shape": "box", "size": np.array([1.0, 0.0, 1.0])}, "size"),
        ({"shape": "cylinder", "radius": 0.1, "length": 0.0}, "length"),
        ({"shape": "sphere", "radius": 0.1, "position": np.array([0.0, np.nan, 0.0])}, "position"),
        ({"shape": "sphere", "radius": 0.1, "wxyz": np.zeros(4)}, "wxyz"),
        ({"shape": "sphere", "radius": 0.1, "motion": np.array([[1.0, 0, 0, 0], [0.5, 0, 0, 0]])}, "motion"),
    ],
)
def test_bad_obstacles_are_rejected(kwargs, needle):
    args = {"name": "o", "position": np.zeros(3), **kwargs}
    with pytest.raises(SceneError, match=needle):
        Obstacle(**args)


def test_quaternion_convention_is_wxyz():
    # 90 degrees about z: x maps to y.
    R = wxyz_to_matrix(np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]))
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_moved_replaces_the_whole_pose_and_keeps_the_shape():
    o = Obstacle(name="b", shape="box", size=np.array([0.2, 0.3, 0.4]), position=np.zeros(3))
    m = o.moved(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 0.0, 2.0]))
    np.testing.assert_allclose(m.position, [1, 2, 3])
    np.testing.assert_allclose(m.wxyz, [0, 0, 0, 1])  # normalised
    np.testing.assert_allclose(m.size, o.size)
    np.testing.assert_allclose(o.position, 0.0)  # the original is untouched
    with pytest.raises(SceneError, match="position"):
        o.moved(np.array([np.nan, 0.0, 0.0]))


def test_packed_rows_hold_each_obstacle_and_a_sphere_that_contains_it():
    """The compiled packing writes every column of every primitive, and each bounding radius
    contains its shape (checked on its farthest points) and is reached by one of them."""
    rng = np.random.default_rng(3)
    obstacles = [
        Obstacle(name="s", shape="sphere", radius=0.12, position=rng.normal(size=3)),
        Obstacle(name="b", shape="box", size=np.array([0.1, 0.3, 0.2]), position=rng.normal(size=3)),
        Obstacle(name="c", shape="capsule", radius=0.05, length=0.4, position=rng.normal(size=3)),
        Obstacle(name="y", shape="cylinder", radius=0.07, length=0.3, position=rng.normal(size=3)),
    ]
    obstacles = [o.moved(o.position, rng.normal(size=4)) for o in obstacles]
    world = ObstacleSet.from_obstacles(obstacles)
    rows = world.packed[0]
    assert rows.shape == (4, 19) and np.isfinite(rows).all()
    np.testing.assert_array_equal(rows[:, 0:3], world.centre)
    np.testing.assert_array_equal(rows[:, 3:12], world.rot.reshape(4, 9))
    np.testing.assert_array_equal(rows[:, 12], world.radius)
    np.testing.assert_array_equal(rows[:, 13:16], world.half)
    np.testing.assert_array_equal(rows[:, 16], world.half_length)
    np.testing.assert_array_equal(rows[:, 18], world.kind)
    # Farthest points of each shape from its centre, in its frame.
    box = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * world.half[1]
    far = [
        np.array([[0.12, 0.0, 0.0]]),
        box,
        np.array([[0.0, 0.0, 0.2 + 0.05], [0.0, 0.0, -0.25]]),
        np.array([[0.07 * math.cos(a), 0.07 * math.sin(a), h] for a in np.linspace(0, 6.3, 64) for h in (-0.15, 0.15)]),
    ]
    for i, pts in enumerate(far):
        reach = np.linalg.norm(pts, axis=1).max()
        assert world.bounding_radius[i] == pytest.approx(reach, rel=1e-9)
        assert rows[i, 17] == world.bounding_radius[i]
