"""The link-link repulsion holds a body off the robot's own links when obstacles push it there.

A layout of issue 13's clutter family (a Panda between eight spheres, one more descending through
the workspace by 1 cm per frame): the spheres push the strip's hand down onto the base link. With
the link-link repulsion reaching only 5 cm (``d0_self`` 0.05, its force at contact a sixth of an
obstacle's), the hand came within a millimetre of link 1 and the certificate of that motion
needed a configuration every few millimetres: ~90 configurations. With the default it keeps
centimetres and the strip stays near its initial size; every certified frame is free under the
judge.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from estrip_core import ElasticStrip, StripParams

from .clutter import certified_sizes

START = np.array([-0.0366, -0.4267, -0.1502, -2.151, -0.1714, 1.785, 0.3995, 0.001, 0.0])
GOAL = np.array([-1.162, -0.3861, -1.1853, -1.9591, -0.7825, 0.8422, 1.0005, 0.001, 0.0])
SPHERES = (  # radius [m], centre [m]
    (0.0548, (0.2186, -0.3896, 0.653)),
    (0.09, (-0.0894, -0.3863, 0.6596)),
    (0.0744, (-0.702, 0.1629, 0.2038)),
    (0.0553, (0.5289, -0.1645, 0.9587)),
    (0.1244, (-0.4785, -0.6643, 0.2299)),
    (0.0995, (-0.2276, 0.5312, 0.5427)),
    (0.1055, (-0.1801, 0.4078, 0.7734)),
    (0.1186, (0.4346, -0.1622, 0.175)),
)
FALLING = (0.1, (0.0448, -0.3762, 1.6))
FRAMES = 60


def _self_distance(robot, Q: np.ndarray) -> float:
    """The smallest distance [m] between the robot's own collision pairs over Q (coal on the meshes)."""
    model, gm = robot.model, robot.collision_model
    data, gd = model.createData(), pin.GeometryData(gm)
    out = np.inf
    for q in Q:
        pin.computeDistances(model, data, gm, gd, q)
        out = min(out, min(r.min_distance for r in gd.distanceResults))
    return out


def _run(robot, params: StripParams) -> tuple[list[int], float]:
    """Sizes of the certified strip per frame, and the smallest self distance [m] of the last one."""
    strip = ElasticStrip(robot, np.stack([START, GOAL]), 24, params)
    sizes = certified_sizes(robot, strip, SPHERES, FALLING, FRAMES, max_updates=50)
    return sizes, _self_distance(robot, np.asarray(strip.configurations))


def test_obstacles_do_not_fold_the_hand_onto_the_base_link(panda):
    assert len(panda.collision_model.collisionPairs) > 0  # the pairs the distance below is taken over
    sizes, self_d = _run(panda, StripParams(min_configs=24))
    short_sizes, short_d = _run(panda, StripParams(min_configs=24, d0_self=0.05))
    # What the default prevents (measured: 97 configurations, the hand 0.2 mm from link 1) ...
    assert short_d < 0.005 and np.mean(short_sizes[20:]) > 60, (short_d, np.mean(short_sizes[20:]))
    # ... and what it keeps (measured: 24 configurations, 96 mm).
    assert self_d > 0.01 and np.mean(sizes[20:]) < 40, (self_d, np.mean(sizes[20:]))
