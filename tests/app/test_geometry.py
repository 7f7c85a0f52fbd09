"""Display geometry: quaternions of rotation matrices, and no memory growth per frame."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from estrip_app.geometry import matrix_to_wxyz, placements


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS:"))


def test_matrix_to_wxyz_matches_pinocchio_including_half_turns():
    rng = np.random.default_rng(0)
    R = [pin.exp3(rng.normal(size=3) * s) for s in (1e-4, 1.0, 3.0) for _ in range(200)]
    R += [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]
    q = matrix_to_wxyz(np.array(R))
    assert q.shape == (len(R), 4)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0) and (q[:, 0] >= 0).all()
    for qk, Rk in zip(q, R, strict=True):
        assert np.allclose(pin.Quaternion(*qk).matrix(), Rk, atol=1e-12)  # pin.Quaternion(w, x, y, z)
    assert matrix_to_wxyz(np.array(R[:6]).reshape(2, 3, 3, 3)).shape == (2, 3, 4)


def test_placements_do_not_grow_memory(mobile_ur5):
    """Regression: pin.Quaternion(matrix) leaked ~70 B per call, 10 MB per 3000 frames."""
    r = mobile_ur5
    data, gdata = r.model.createData(), r.collision_model.createData()
    Q = np.tile(r.q_nominal, (5, 1))
    for _ in range(200):  # warm up allocator pools
        placements(r.model, r.collision_model, Q, data, gdata)
    before = _rss_mb()
    for k in range(3000):
        placements(r.model, r.collision_model, Q + 1e-4 * (k % 7), data, gdata)
    assert _rss_mb() - before < 3.0
