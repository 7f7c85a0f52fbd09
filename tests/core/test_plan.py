"""The plan's nearest parameters (where a route's configurations sit on the plan), compiled,
against the numpy statement of the same projection."""

import numpy as np
import pytest

from estrip_core.plan import monotone, nearest_parameters


def _numpy_nearest(points: np.ndarray, polyline: np.ndarray, knots: np.ndarray) -> np.ndarray:
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("sf,sf->s", ab, ab), 1e-18)
    t = np.clip(np.einsum("ksf,sf->ks", points[:, None, :] - a[None], ab) / L2, 0.0, 1.0)
    d = np.linalg.norm(points[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=2)
    s = np.argmin(d, axis=1)
    return knots[s] + t[np.arange(len(points)), s] * (knots[s + 1] - knots[s])


@pytest.mark.parametrize("features", [2, 3, 9])
def test_nearest_parameters_are_the_numpy_projection(features):
    rng = np.random.default_rng(features)
    V = np.cumsum(rng.random((65, features)) + 0.05, axis=0)  # increasing in every feature
    V[7] = V[6]  # a segment of zero length
    knots = np.sort(rng.random(65))
    P = np.concatenate(
        [
            V[rng.integers(0, 65, 40)] + 0.3 * rng.normal(size=(40, features)),  # near the polyline
            V[:1] - 5.0,  # beyond its ends
            V[-1:] + 5.0,
            V[10:11],  # on a vertex
        ]
    )
    got = nearest_parameters(P, V, knots)
    np.testing.assert_allclose(got, _numpy_nearest(P, V, knots), atol=1e-12)
    assert got[-3] == pytest.approx(knots[0]) and got[-2] == pytest.approx(knots[-1])
    assert got[-1] == pytest.approx(knots[10])


def test_monotone_runs_from_the_start_to_the_goal():
    u = monotone(np.array([0.5, 0.2, 0.7, 0.6, 0.9]), 0.3)
    assert u[0] == 0.3 and u[-1] == 1.0 and np.all(np.diff(u) >= 0)


def test_the_path_at_parameters_is_numpy_s_interpolation_of_each_joint(panda):
    """PlannedPath.at in one compiled pass against the numpy statement: each joint's
    ``np.interp`` at the parameters clipped to [0, 1], bit for bit, with parameters outside
    [0, 1], on the knots, NaN, and a repeated waypoint (a segment of zero length)."""
    from estrip_core.plan import PlannedPath

    rng = np.random.default_rng(0)
    for t in range(200):
        K = int(rng.integers(2, 40))
        W = np.clip(panda.q_nominal + 0.3 * rng.normal(size=(K, panda.nq)), panda.lower, panda.upper)
        if t % 7 == 0:
            W[1] = W[0]
        path = PlannedPath(panda, W)
        u = np.concatenate([rng.uniform(-0.2, 1.2, 30), path.knots, [np.nan, 0.0, 1.0, -0.0]])
        if t % 3 == 0:
            u = np.sort(u)
        want = np.stack([np.interp(np.clip(u, 0.0, 1.0), path.knots, W[:, k]) for k in range(panda.nq)], axis=1)
        np.testing.assert_array_equal(path.at(u), want)
