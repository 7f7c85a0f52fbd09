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
