"""Spines enclose the real collision geometry: every vertex of every mesh or primitive is inside."""

import numpy as np
import pytest
import trimesh

from estrip_core import load_robot, robot_names
from estrip_core.spines import ENCLOSURE_PADDING


def _distance_to_segment(P, a, b):
    ab = b - a
    denom = ab @ ab
    t = np.zeros(len(P)) if denom < 1e-18 else np.clip((P - a) @ ab / denom, 0, 1)
    return np.linalg.norm(P - (a + t[:, None] * ab), axis=1)


def _surface_points(geom, rng):
    """Points of the geometry in its own frame, from an independent source per kind."""
    g = geom.geometry
    kind = type(g).__name__
    if kind.startswith("BVHModel"):
        mesh = trimesh.load(geom.meshPath, force="mesh")
        return np.asarray(mesh.vertices) * np.asarray(geom.meshScale)
    if kind == "Box":
        h = np.asarray(g.halfSide)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        return np.vstack([corners, rng.uniform(-1, 1, (200, 3)) * h])
    dirs = rng.normal(size=(400, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    if kind == "Sphere":
        return dirs * g.radius
    if kind == "Capsule":
        z = rng.uniform(-g.halfLength, g.halfLength, 400)
        return dirs * g.radius + np.stack([0 * z, 0 * z, z], 1)
    if kind == "Cylinder":
        ang = rng.uniform(0, 2 * np.pi, 400)
        z = rng.choice([-g.halfLength, g.halfLength], 400)
        return np.stack([g.radius * np.cos(ang), g.radius * np.sin(ang), z], 1)
    raise AssertionError(f"no test points for {kind}")


@pytest.mark.parametrize("name", robot_names())
def test_every_vertex_is_inside_its_capsule(name):
    rng = np.random.default_rng(0)
    robot = load_robot(name)
    sp = robot.spines
    for k, geom in enumerate(robot.collision_model.geometryObjects):
        pts = _surface_points(geom, rng)
        M = geom.placement
        in_joint = pts @ M.rotation.T + M.translation
        d = _distance_to_segment(in_joint, sp.a[k], sp.b[k])
        assert d.max() <= sp.radius[k], f"{name}/{geom.name}: a vertex is {d.max() - sp.radius[k]:.2e} m outside"
        assert sp.joint[k] == geom.parentJoint


def test_capsules_are_reasonably_tight(ur5):
    # Enclosing is required; a capsule much fatter than the link would make the strip useless.
    sp = ur5.spines
    forearm = sp.names.index("forearm_link_0")
    assert 0.3 < sp.length[forearm] < 0.45 and sp.radius[forearm] < 0.1
    assert np.all(sp.radius > ENCLOSURE_PADDING)
