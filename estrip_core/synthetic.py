"""Synthetic sensor data: the points a depth camera sees of a few primitives.

For the point-cloud benchmark case and the shipped point-cloud scene: a pinhole camera casts
one ray per pixel against boxes, spheres and upright cylinders (exact ray intersections, no
noise) and keeps the nearest hit of each ray, as a depth image back-projected to 3-D would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Primitive:
    """A solid the camera sees, axis-aligned.

    Attributes:
        shape: ``"box"``, ``"sphere"`` or ``"cylinder"`` (axis along world z).
        centre: [m], shape (3,).
        size: box full extents (3,); sphere (r, r, r); cylinder (r, r, length) [m].
    """

    shape: str
    centre: tuple[float, float, float]
    size: tuple[float, float, float]


def _box_hits(o: np.ndarray, d: np.ndarray, p: Primitive) -> np.ndarray:
    """Ray parameter of the first hit of rays o + t d (N, 3) on a box (inf where none)."""
    lo = np.asarray(p.centre) - 0.5 * np.asarray(p.size)
    hi = np.asarray(p.centre) + 0.5 * np.asarray(p.size)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)


def _sphere_hits(o: np.ndarray, d: np.ndarray, p: Primitive) -> np.ndarray:
    oc = o - np.asarray(p.centre)
    b = np.einsum("ij,ij->i", oc, d)
    c = np.einsum("ij,ij->i", oc, oc) - p.size[0] ** 2
    disc = b * b - c
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def _cylinder_hits(o: np.ndarray, d: np.ndarray, p: Primitive) -> np.ndarray:
    r, half = p.size[0], 0.5 * p.size[2]
    oc = o - np.asarray(p.centre)
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = oc[:, 0] * d[:, 0] + oc[:, 1] * d[:, 1]
    c = oc[:, 0] ** 2 + oc[:, 1] ** 2 - r * r
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        z = oc[:, 2] + t_side * d[:, 2]
        side = np.where((disc >= 0) & (a > 1e-12) & (t_side > 0) & (np.abs(z) <= half), t_side, np.inf)
        t_cap = (np.where(oc[:, 2] > 0, half, -half) - oc[:, 2]) / d[:, 2]
        xy = oc[:, :2] + t_cap[:, None] * d[:, :2]
        cap = np.where((t_cap > 0) & ((xy**2).sum(axis=1) <= r * r), t_cap, np.inf)
    return np.minimum(side, cap)


_HITS = {"box": _box_hits, "sphere": _sphere_hits, "cylinder": _cylinder_hits}


def depth_camera_points(
    primitives: list[Primitive],
    eye: np.ndarray,
    target: np.ndarray,
    width: int = 320,
    height: int = 240,
    fov_deg: float = 60.0,
    max_range: float = 8.0,
) -> np.ndarray:
    """The points a pinhole camera at ``eye`` looking at ``target`` (z up) sees, shape (N, 3) [m]:
    one per pixel whose ray hits a primitive within ``max_range``, row by row."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
    u, v = np.meshgrid(np.arange(width) - (width - 1) / 2, np.arange(height) - (height - 1) / 2)
    d = f * forward + u.reshape(-1, 1) * right - v.reshape(-1, 1) * up
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(eye, d.shape)
    t = np.full(len(d), np.inf)
    for p in primitives:
        t = np.minimum(t, _HITS[p.shape](o, d, p))
    hit = t <= max_range
    return eye + t[hit, None] * d[hit]


def shelf_scene() -> list[Primitive]:
    """A cabinet with a shelf board, a board on a post, a bin and a ball beside the mobile
    robot's drive along x (the benchmark's path; nearest at y = 0.5 m, inside the influence
    distance of the arm), with no floor (a segmented cloud)."""
    return [
        Primitive("box", (1.0, 0.9, 0.45), (1.2, 0.5, 0.9)),  # cabinet
        Primitive("box", (1.0, 0.7, 0.95), (1.2, 0.3, 0.04)),  # shelf board
        Primitive("box", (2.3, 0.75, 0.6), (0.6, 0.4, 0.04)),  # a second board on a post
        Primitive("cylinder", (2.3, 0.75, 0.3), (0.04, 0.04, 0.6)),
        Primitive("cylinder", (3.2, 0.75, 0.35), (0.2, 0.2, 0.7)),  # bin
        Primitive("sphere", (1.9, 0.62, 1.05), (0.12, 0.12, 0.12)),  # ball
    ]


def shelf_points(count: int, seed: int = 0) -> np.ndarray:
    """``count`` points of :func:`shelf_scene` seen from the robot's side of the path, shape
    (count, 3) [m]: the camera's resolution is raised until it sees that many, then ``count``
    of them are drawn (seeded)."""
    prims = shelf_scene()
    eye, target = np.array([2.0, -0.9, 1.4]), np.array([2.0, 0.8, 0.6])
    width = 160
    while True:
        pts = depth_camera_points(prims, eye, target, width, width * 3 // 4, fov_deg=90.0)
        if len(pts) >= count:
            break
        width = int(width * 1.5)
    idx = np.sort(np.random.default_rng(seed).choice(len(pts), count, replace=False))
    return pts[idx]
