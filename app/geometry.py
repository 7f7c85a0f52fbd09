"""Display geometry: robot meshes as vertex/face arrays, and the one quaternion conversion.

Pinocchio stores rotations as matrices (and quaternions as xyzw); viser takes wxyz. Every
conversion the app makes goes through :func:`matrix_to_wxyz` here.
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin
import trimesh

from estrip_core import Obstacle


def matrix_to_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z) of rotation matrices, batched (Shepperd's method).

    Not ``pin.Quaternion(R)``: with pin 4.1 / eigenpy 3.13 each construction from a numpy matrix
    leaks about 70 bytes, which at 30 frames a second over 45 placements grew a running app's
    memory by several MB a minute (found by the soak test).

    Args:
        R: rotations, shape (..., 3, 3).

    Returns:
        Quaternions, shape (..., 4), w >= 0.
    """
    R = np.asarray(R, float)
    m = R.reshape(-1, 3, 3)
    r00, r11, r22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    # Four candidate formulas; each is well conditioned where its leading term is largest.
    lead = np.stack([r00 + r11 + r22, r00 - r11 - r22, r11 - r00 - r22, r22 - r00 - r11], axis=1)
    k = np.argmax(lead, axis=1)
    s = 2.0 * np.sqrt(np.maximum(1.0 + lead[np.arange(len(m)), k], 1e-12))  # 4 |q_k|
    a = m[:, 2, 1] - m[:, 1, 2]
    b = m[:, 0, 2] - m[:, 2, 0]
    c = m[:, 1, 0] - m[:, 0, 1]
    xy = m[:, 0, 1] + m[:, 1, 0]
    xz = m[:, 0, 2] + m[:, 2, 0]
    yz = m[:, 1, 2] + m[:, 2, 1]
    quarter = s / 4.0
    cand = np.stack(
        [
            np.stack([quarter, a / s, b / s, c / s], axis=1),
            np.stack([a / s, quarter, xy / s, xz / s], axis=1),
            np.stack([b / s, xy / s, quarter, yz / s], axis=1),
            np.stack([c / s, xz / s, yz / s, quarter], axis=1),
        ],
        axis=1,
    )  # (N, 4 cases, 4)
    q = cand[np.arange(len(m)), k]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(*R.shape[:-2], 4)


@dataclass(frozen=True)
class BodyMesh:
    """One geometry object of a robot, ready to draw.

    Attributes:
        name: the geometry object's name (unique in its model).
        index: its index in the GeometryModel (for ``GeometryData.oMg``).
        vertices: mesh vertices in the geometry frame [m], shape (V, 3), float32.
        faces: triangle indices, shape (F, 3), uint32.
        color: RGB in 0..255, shape (3,).
    """

    name: str
    index: int
    vertices: np.ndarray
    faces: np.ndarray
    color: tuple[int, int, int]


def _primitive(geometry: coal.CollisionGeometry) -> trimesh.Trimesh | None:
    if isinstance(geometry, coal.Box):
        return trimesh.creation.box(extents=2 * np.asarray(geometry.halfSide))
    if isinstance(geometry, coal.Sphere):
        return trimesh.creation.icosphere(subdivisions=2, radius=geometry.radius)
    if isinstance(geometry, coal.Cylinder):
        return trimesh.creation.cylinder(radius=geometry.radius, height=2 * geometry.halfLength, sections=24)
    if isinstance(geometry, coal.Capsule):
        return trimesh.creation.capsule(height=2 * geometry.halfLength, radius=geometry.radius, count=[12, 12])
    return None


def _mesh(obj: pin.GeometryObject) -> trimesh.Trimesh | None:
    mesh = _primitive(obj.geometry)
    if mesh is not None:
        return mesh
    if not obj.meshPath:
        return None
    loaded = trimesh.load(obj.meshPath, force="mesh")
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        return None
    loaded.apply_scale(np.asarray(obj.meshScale, float))
    return loaded


def robot_meshes(geometry_model: pin.GeometryModel) -> list[BodyMesh]:
    """The drawable meshes of a geometry model (visual or collision), in model order.

    Geometry a mesh cannot be made of (e.g. an unreadable file) is skipped, not fatal: the
    display is for people, collision checking does not depend on it.
    """
    out = []
    for index, obj in enumerate(geometry_model.geometryObjects):
        try:
            mesh = _mesh(obj)
        except Exception:  # noqa: BLE001 - a broken display mesh must not stop the app
            mesh = None
        if mesh is None:
            continue
        rgb = np.clip(np.asarray(obj.meshColor[:3], float), 0, 1)
        if rgb.max() < 0.05:  # unset colour (black): a neutral grey reads better
            rgb = np.array([0.55, 0.58, 0.62])
        r, g, b = (int(c) for c in (255 * rgb).round())
        out.append(
            BodyMesh(
                name=obj.name,
                index=index,
                vertices=np.asarray(mesh.vertices, np.float32),
                faces=np.asarray(mesh.faces, np.uint32),
                color=(r, g, b),
            )
        )
    return out


def placements(
    model: pin.Model,
    geometry_model: pin.GeometryModel,
    q: np.ndarray,
    data: pin.Data | None = None,
    geometry_data: pin.GeometryData | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """World poses of every geometry object at configurations ``q``.

    Args:
        q: configurations, shape (K, nq).

    Returns:
        positions (K, G, 3) [m] and wxyz (K, G, 4), G the number of geometry objects.
    """
    q = np.atleast_2d(np.asarray(q, float))
    data = data if data is not None else model.createData()
    geometry_data = geometry_data if geometry_data is not None else geometry_model.createData()
    G = len(geometry_model.geometryObjects)
    pos = np.zeros((len(q), G, 3))
    rot = np.zeros((len(q), G, 3, 3))
    for k, qk in enumerate(q):
        pin.forwardKinematics(model, data, qk)
        pin.updateGeometryPlacements(model, data, geometry_model, geometry_data)
        for g, M in enumerate(geometry_data.oMg):
            pos[k, g] = M.translation
            rot[k, g] = M.rotation
    return pos, matrix_to_wxyz(rot)


#: At most this many points of a cloud are drawn: an even subsample beyond (software WebGL in a
#: browser without a GPU draws 20 000 points at its frame rate; the certificate uses every point).
MAX_DRAWN_POINTS = 20_000


def obstacle_mesh(o: Obstacle) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float32 [m] and faces (F, 3) uint32 of an obstacle's surface in its own frame
    (capsules and cylinders along local z; a mesh: its own triangles, scaled as the file was read).
    A point cloud has no surface: see :func:`drawn_points`."""
    if o.shape == "mesh":
        assert o.geometry is not None  # an Obstacle's invariant
        return np.asarray(o.geometry.vertices, np.float32), np.asarray(o.geometry.faces, np.uint32)
    if o.shape == "capsule":
        m = trimesh.creation.capsule(height=o.length, radius=o.radius, count=[16, 16])
    elif o.shape == "cylinder":
        m = trimesh.creation.cylinder(radius=o.radius, height=o.length, sections=32)
    elif o.shape == "box":
        m = trimesh.creation.box(extents=o.size)
    else:
        m = trimesh.creation.icosphere(subdivisions=3, radius=o.radius)
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)


def drawn_points(points: np.ndarray, cap: int = MAX_DRAWN_POINTS) -> np.ndarray:
    """The points of a cloud that are drawn: all of them up to ``cap``, else ``cap`` of them spread
    evenly over the array (a file's order keeps each part of the scene in proportion).

    Args:
        points: (N, 3) [m].

    Returns:
        (min(N, cap), 3) float32.
    """
    p = np.asarray(points, np.float32)
    if len(p) <= cap:
        return p
    return p[np.round(np.linspace(0, len(p) - 1, cap)).astype(np.int64)]


def shape_pivot(o: Obstacle) -> np.ndarray:
    """Where an obstacle's gizmo sits, in the obstacle's frame [m], shape (3,): its origin for a
    primitive (its centre), the centre of the bounding box for a mesh or a cloud (whose origin
    may be on the floor or, for a sensor's cloud, the world's origin, far from its points)."""
    if o.geometry is None:
        return np.zeros(3)
    v = np.asarray(o.geometry.vertices, float)
    return (v.min(axis=0) + v.max(axis=0)) / 2


def rotate(wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` (3,) rotated by the unit quaternion ``wxyz`` (4,)."""
    w, u = float(wxyz[0]), np.asarray(wxyz[1:], float)
    t = 2.0 * np.cross(u, v)
    return np.asarray(v, float) + w * t + np.cross(u, t)


def gizmo_pose(o: Obstacle) -> tuple[np.ndarray, np.ndarray]:
    """The pose of an obstacle's gizmo in the world: position (3,) [m] at its pivot
    (:func:`shape_pivot`) and the obstacle's orientation wxyz (4,)."""
    pivot = shape_pivot(o)
    if not pivot.any():
        return o.position, o.wxyz
    return o.position + rotate(o.wxyz, pivot), o.wxyz


def obstacle_pose(pivot: np.ndarray, position: np.ndarray, wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An obstacle's pose from a pose a client sent for its gizmo (the inverse of :func:`gizmo_pose`).

    The client's values are unchecked: what is not a finite position (3,) and a non-zero
    quaternion (4,) is returned as it came, for the Inbox to refuse with its own words.
    """
    if not np.any(pivot):
        return position, wxyz
    try:
        with np.errstate(all="ignore"):
            p, q = np.asarray(position, float).reshape(3), np.asarray(wxyz, float).reshape(4)
            n = float(np.linalg.norm(q))
            if not (np.isfinite(p).all() and np.isfinite(q).all() and np.isfinite(n) and n > 1e-9):
                return position, wxyz
            q = q / n
            return p - rotate(q, pivot), q
    except (TypeError, ValueError, OverflowError):
        return position, wxyz
