"""Task-consistent modification (paper §3, Eqs. (4)-(7)): task frames, their Jacobians, the
dynamically consistent generalised inverse and the null-space projector.

Everything is batched over the strip's n configurations. Shapes: ``J`` task Jacobians
(n, m, nv) with m = 6 for an end-effector task (linear rows first, in LOCAL_WORLD_ALIGNED:
the velocity of the frame origin and the angular velocity, both in world axes) or m = 3 for the
base task; ``A`` joint-space inertia (n, nv, nv) from ``crba``.

Eq. (6) splits torques into ``J^T F`` and ``(I - J^T Jbar^T) Gamma_0``. The strip works with
displacements, ``dq = A^-1 Gamma``; with ``N = I - Jbar J`` one has ``N A^-1 = A^-1 (I - J^T
Jbar^T)``, so projecting the displacement with N is exactly Eq. (6)'s null-space torque mapped
through the dynamic model, and ``J N = 0``: the task frame does not move to first order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .errors import SceneError, shown
from .robot import BASE_JOINT_NAMES, Robot

TASK_MODES = ("free", "end_effector", "base")

#: Relative damping of the task-space inertia inverse: eigenvalues of ``J A^-1 J^T`` below
#: ``DAMPING * largest`` are damped (a singular direction gets a bounded, not infinite, gain).
DAMPING = 1e-8


@dataclass(frozen=True)
class Task:
    """What the strip must keep while it deforms (DESIGN ``task``).

    Attributes:
        mode: ``"free"``, ``"end_effector"`` or ``"base"``.
        frame: the task frame's name (end_effector mode), else None.
        joint: the joint the task frame (or the base body) is attached to; 0 in free mode.
        local_rot, local_pos: the frame's placement in that joint's frame, (3, 3) and (3,) [m].
        base_dofs: velocity indices of the planned base motion (base mode), shape (m,).
        posture: desired posture of the joints that are not base joints, shape (nq,), or None
            for the planned configuration (the default, §2.7).
    """

    mode: str = "free"
    frame: str | None = None
    joint: int = 0
    local_rot: np.ndarray = field(default_factory=lambda: np.eye(3))
    local_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    base_dofs: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    posture: np.ndarray | None = None

    @property
    def dim(self) -> int:
        """Task dimension m: 6 (pose), len(base_dofs) (base), 0 (free)."""
        return {"free": 0, "end_effector": 6, "base": len(self.base_dofs)}[self.mode]

    @staticmethod
    def build(robot: Robot, mode: str = "free", frame: str | None = None, posture=None) -> Task:
        """The task for ``robot``; raises SceneError naming ``task.mode``/``task.frame``/``task.posture``."""
        if mode not in TASK_MODES:
            raise SceneError(f"task.mode must be one of {', '.join(TASK_MODES)}, got {shown(mode)}")
        model = robot.model
        post = None
        if posture is not None:
            if isinstance(posture, str):
                if posture != "nominal":
                    raise SceneError(
                        f"task.posture must be 'plan', 'nominal' or {robot.nq} joint values, got {shown(posture)}"
                    )
                post = robot.q_nominal.copy()
            else:
                post = np.asarray(posture, dtype=float)
                if post.shape != (robot.nq,):
                    raise SceneError(f"task.posture must have {robot.nq} joint values, got shape {post.shape}")
                if not np.all(np.isfinite(post)):
                    raise SceneError("task.posture must be finite")
                if np.any(post < robot.lower - 1e-9) or np.any(post > robot.upper + 1e-9):
                    raise SceneError("task.posture must lie inside the joint limits")
        if mode == "free":
            if frame is not None:
                raise SceneError("task.frame is only meaningful with task.mode 'end_effector'")
            return Task(posture=post)
        if mode == "end_effector":
            name = robot.tool_frame if frame is None else frame
            if not isinstance(name, str) or not model.existFrame(name):
                raise SceneError(f"task.frame {shown(name)} is not a frame of robot {robot.name!r}")
            f = model.frames[model.getFrameId(name)]
            return Task(
                mode=mode,
                frame=name,
                joint=int(f.parentJoint),
                local_rot=np.array(f.placement.rotation),
                local_pos=np.array(f.placement.translation),
                posture=post,
            )
        if frame is not None:
            raise SceneError("task.frame is only meaningful with task.mode 'end_effector'")
        names = [model.names[j] for j in range(1, model.njoints)]
        if not all(b in names for b in BASE_JOINT_NAMES):
            raise SceneError(f"task.mode 'base' needs a mobile robot; {robot.name!r} has no base joints")
        ids = [model.getJointId(b) for b in BASE_JOINT_NAMES]
        dofs = np.array([model.joints[j].idx_v for j in ids], dtype=int)
        return Task(mode=mode, joint=int(max(ids)), base_dofs=dofs, posture=post)


def frame_poses(joint_pos: np.ndarray, joint_rot: np.ndarray, task: Task) -> tuple[np.ndarray, np.ndarray]:
    """World pose of the task frame, position (n, 3) [m] and rotation (n, 3, 3).

    Args:
        joint_pos, joint_rot: joint frames of the strip, (n, njoints, 3) and (n, njoints, 3, 3).
    """
    R = joint_rot[:, task.joint]
    return R @ task.local_pos + joint_pos[:, task.joint], R @ task.local_rot


def frame_jacobian(J: np.ndarray, support: np.ndarray, joint: int, p: np.ndarray) -> np.ndarray:
    """LOCAL_WORLD_ALIGNED Jacobian of a frame at ``p`` on ``joint``'s body, shape (n, 6, nv).

    From Pinocchio's WORLD joint Jacobians (spatial velocity at the world origin): the frame
    origin moves at ``J_v + J_w x p``, it turns at ``J_w``, over the supporting joints only.

    Args:
        J: WORLD joint Jacobians, (n, 6, nv); support: (njoints, nv) (``support_matrix``);
        p: the frame origins [m], (n, 3).
    """
    out = J * support[joint][None, None, :]  # rows (J_v, J_w), then J_v += J_w x p
    w0, w1, w2 = out[:, 3], out[:, 4], out[:, 5]
    p0, p1, p2 = p[:, 0:1], p[:, 1:2], p[:, 2:3]
    out[:, 0] += w1 * p2 - w2 * p1
    out[:, 1] += w2 * p0 - w0 * p2
    out[:, 2] += w0 * p1 - w1 * p0
    return out


def log3(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotations R (n, 3, 3) [rad], shape (n, 3) (Pinocchio's ``log3``, batched)."""
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    sin = np.sin(theta)
    small = sin < 1e-6
    scale = np.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * np.where(small, 1.0, sin)))
    w = v * scale[:, None]
    near_pi = (theta > np.pi - 1e-3) & small
    if near_pi.any():  # the antisymmetric part vanishes at pi: take the axis from R + I
        for i in np.flatnonzero(near_pi):
            w[i] = pin.log3(R[i])
    return w


def pose_error(p: np.ndarray, R: np.ndarray, p_ref: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """The twist (in world axes) that takes the frame to its reference, shape (n, 6).

    Position rows ``p_ref - p`` [m]; orientation rows ``log3(R_ref R^T)`` [rad]. For a small
    error this is what ``pin.log6`` gives in LOCAL_WORLD_ALIGNED, and ``J dq = e`` closes it.
    """
    return np.concatenate([p_ref - p, log3(R_ref @ np.transpose(R, (0, 2, 1)))], axis=1)


def dynamically_consistent_inverse(J: np.ndarray, A: np.ndarray, damping: float = DAMPING):
    """Jbar = A^-1 J^T Lambda with Lambda = (J A^-1 J^T)^-1 (Eq. (7)), damped near singularities.

    Lambda is the task-space kinetic energy matrix of Eq. (4). It is inverted through its
    eigenvalues ``s``, each replaced by ``s / (s^2 + lambda^2)`` with ``lambda = damping * s_max``:
    exact away from singularities, bounded (never inf or NaN) at them.

    Args:
        J: task Jacobians, (n, m, nv); A: joint-space inertia, (n, nv, nv).

    Returns:
        Jbar (n, nv, m) and Lambda (n, m, m).
    """
    AiJt = np.linalg.solve(A, np.transpose(J, (0, 2, 1)))  # (n, nv, m)
    G = J @ AiJt  # J A^-1 J^T, (n, m, m)
    G = 0.5 * (G + np.transpose(G, (0, 2, 1)))
    s, V = np.linalg.eigh(G)
    s = np.maximum(s, 0.0)
    lam2 = np.maximum((damping * s.max(axis=1, keepdims=True)) ** 2, 1e-30)
    inv = s / (s * s + lam2)
    Lam = np.einsum("nij,nj,nkj->nik", V, inv, V)
    return AiJt @ Lam, Lam


def null_space_projector(J: np.ndarray, Jbar: np.ndarray) -> np.ndarray:
    """N = I - Jbar J, shape (n, nv, nv): displacements N dq leave the task frame still (J N = 0)."""
    nv = J.shape[2]
    return np.eye(nv)[None] - Jbar @ J
