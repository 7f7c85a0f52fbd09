"""Obstacles: spheres, boxes, capsules, cylinders, meshes and point clouds with a pose and
optional keyframed motion.

An :class:`Obstacle` is the scene-file description (one object, immutable). An
:class:`ObstacleSet` is the world at one instant as arrays, which is what the distance
functions take: positions (M, 3), rotations (M, 3, 3), shape dimensions (M, ...) and, for
meshes and point clouds, their :class:`~estrip_core.meshes.Geometry` (shared, never copied per
pose). Quaternions are ``wxyz`` (viser's order) everywhere in this package.
"""

from __future__ import annotations

import functools
import math
import weakref
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from .bvh import NODE_COLUMNS
from .errors import SceneError
from .jit import jit
from .meshes import Geometry

SHAPES = ("sphere", "box", "capsule", "cylinder", "mesh", "points")
SPHERE, BOX, CAPSULE, CYLINDER, MESH, POINTS = range(len(SHAPES))
#: Shapes whose geometry is a :class:`~estrip_core.meshes.Geometry` (a file or inline points).
GEOMETRY_SHAPES = ("mesh", "points")

#: Columns of the obstacle rows of :attr:`ObstacleSet.packed`, one row per obstacle: centre (3),
#: rotation row-major (9), radius, half extents (3), half length, bounding radius, kind. A mesh
#: or point cloud keeps its first node, first primitive row and primitive stride where a box
#: keeps its half extents (``_NODE0``, ``_PRIM0``, ``_STRIDE``), and a point cloud its points'
#: radius in ``_RADIUS``.
_CENTRE, _ROT, _RADIUS, _HALF, _HALF_LENGTH, _BOUND, _KIND = 0, 3, 12, 13, 16, 17, 18
_NODE0, _PRIM0, _STRIDE = _HALF, _HALF + 1, _HALF + 2
PACKED_COLUMNS = 19

#: A point of a cloud is kept clear of as the ball of this many times its ``radius``: the ball
#: around the icosahedron the judge (``tools/check_result.py``) checks for it, which contains the
#: point's ball (circumradius / inradius of a regular icosahedron, 1.2584, rounded up).
POINT_RADIUS_FACTOR = 1.2585

#: The world as the compiled kernels take it (see :attr:`ObstacleSet.packed`).
Packed = tuple[np.ndarray, np.ndarray, np.ndarray]


def wxyz_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a (normalised here) quaternion in ``wxyz`` order, shape (3, 3)."""
    w, x, y, z = np.asarray(wxyz, dtype=float) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _finite(name: str, value, shape: tuple[int, ...] | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if shape is not None and arr.shape != shape:
        raise SceneError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise SceneError(f"{name} must be finite, got {value!r}")
    return arr


@dataclass(frozen=True)
class Obstacle:
    """One obstacle.

    Attributes:
        name: unique name.
        shape: one of ``SHAPES``.
        radius: sphere, capsule and cylinder radius; the radius of each point of a cloud [m].
        size: box full extents (x, y, z) [m].
        length: capsule and cylinder length along local z [m] (a capsule's cylindrical part).
        position: centre in the world [m], shape (3,) (a mesh's or cloud's frame origin).
        wxyz: orientation quaternion, shape (4,).
        motion: piecewise-linear keyframes ``(t [s], x, y, z [m])``, shape (K, 4), times
            increasing; the position is held before the first and after the last keyframe.
        geometry: a mesh's triangles or a cloud's points in the obstacle's frame (scaled).
        scale: the scale a mesh file was read with, shape (3,) (already in ``geometry``).
    """

    name: str
    shape: str
    position: np.ndarray
    wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    radius: float = 0.0
    size: np.ndarray = field(default_factory=lambda: np.zeros(3))
    length: float = 0.0
    motion: np.ndarray | None = None
    geometry: Geometry | None = field(default=None, repr=False, compare=False)
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))

    @property
    def mesh_or_cloud(self) -> Geometry:
        """A mesh's triangles or a cloud's points (only those shapes have them)."""
        if self.geometry is None:
            raise SceneError(f"obstacle {self.name!r}: a {self.shape} has no mesh or point geometry")
        return self.geometry

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise SceneError(f"obstacle {self.name!r}: unknown shape {self.shape!r} (one of {', '.join(SHAPES)})")
        object.__setattr__(self, "position", _finite(f"obstacle {self.name!r} position", self.position, (3,)))
        q = _finite(f"obstacle {self.name!r} wxyz", self.wxyz, (4,))
        scale = float(np.max(np.abs(q)))  # scaled first: the norm of [1e300, 1e300, 0, 0] overflows
        if scale == 0.0 or scale * np.linalg.norm(q / scale) < 1e-9:
            raise SceneError(f"obstacle {self.name!r}: wxyz must not be zero")
        q = q / scale
        object.__setattr__(self, "wxyz", q / np.linalg.norm(q))
        object.__setattr__(self, "size", _finite(f"obstacle {self.name!r} size", self.size, (3,)))
        for key in ("radius", "length"):
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise SceneError(f"obstacle {self.name!r}: {key} must be a finite number >= 0, got {v!r}")
        if self.shape in ("sphere", "capsule", "cylinder", "points") and self.radius <= 0:
            raise SceneError(f"obstacle {self.name!r}: radius must be > 0, got {self.radius!r}")
        if self.shape in GEOMETRY_SHAPES:
            if not isinstance(self.geometry, Geometry) or self.geometry.kind != self.shape:
                raise SceneError(f"obstacle {self.name!r}: a {self.shape} needs its {self.shape} geometry")
        elif self.geometry is not None:
            raise SceneError(f"obstacle {self.name!r}: a {self.shape} has no mesh or point geometry")
        object.__setattr__(self, "scale", _finite(f"obstacle {self.name!r} scale", self.scale, (3,)))
        if self.shape == "cylinder" and self.length <= 0:
            raise SceneError(f"obstacle {self.name!r}: length must be > 0, got {self.length!r}")
        if self.shape == "box" and np.any(self.size <= 0):
            raise SceneError(f"obstacle {self.name!r}: size must be > 0 in every axis, got {self.size.tolist()}")
        if self.motion is not None:
            m = _finite(f"obstacle {self.name!r} motion", self.motion)
            if m.ndim != 2 or m.shape[1] != 4 or len(m) == 0:
                raise SceneError(f"obstacle {self.name!r}: motion must be a list of [t, x, y, z] keyframes")
            if np.any(np.diff(m[:, 0]) <= 0):
                raise SceneError(f"obstacle {self.name!r}: motion keyframe times must increase")
            object.__setattr__(self, "motion", m)

    def position_at(self, t: float) -> np.ndarray:
        """Position at time ``t`` [s] from the keyframes (the static position without motion)."""
        if self.motion is None:
            return self.position
        m = self.motion
        return np.array([np.interp(t, m[:, 0], m[:, k]) for k in (1, 2, 3)])

    def moved(self, position: np.ndarray, wxyz: np.ndarray | None = None) -> Obstacle:
        """A copy at a new pose (the whole pose at once; keyframes kept)."""
        return replace(
            self, position=np.asarray(position, float), wxyz=self.wxyz if wxyz is None else np.asarray(wxyz, float)
        )


@dataclass(frozen=True)
class ObstacleSet:
    """The world at one instant, as arrays over its M obstacles.

    Attributes:
        names: obstacle names, length M.
        kind: shape index into ``SHAPES``, shape (M,).
        centre: positions [m], shape (M, 3).
        rot: rotations (obstacle frame to world), shape (M, 3, 3).
        radius: radius of spheres, capsules, cylinders [m] (0 for boxes), shape (M,).
        half: half extents of boxes [m] (0 otherwise), shape (M, 3).
        half_length: half length of capsules and cylinders along local z [m], shape (M,).
        geometry: each obstacle's mesh or point geometry (None for primitives), length M.
    """

    names: tuple[str, ...]
    kind: np.ndarray
    centre: np.ndarray
    rot: np.ndarray
    radius: np.ndarray
    half: np.ndarray
    half_length: np.ndarray
    geometry: tuple[Geometry | None, ...] = ()

    def geometry_of(self, i: int) -> Geometry | None:
        """Obstacle i's mesh or point geometry (None for a primitive)."""
        return self.geometry[i] if i < len(self.geometry) else None

    @property
    def count(self) -> int:
        return len(self.names)

    @property
    def bounding_radius(self) -> np.ndarray:
        """Radius of the smallest centred sphere containing each obstacle [m], shape (M,).

        Sphere r, box |half|, capsule r + l/2, cylinder hypot(r, l/2); the unused dimensions of
        each shape are 0, so one expression covers them all (:func:`_pack_rows`). A mesh: its
        farthest vertex; a point cloud: its farthest point plus the points' kept-clear radius.
        """
        return self.packed[0][:, _BOUND].copy()

    @property
    def has_geometry(self) -> bool:
        """Whether any obstacle is a mesh or a point cloud (whose distances are hierarchy
        queries, dearer than a primitive's)."""
        return bool(self._geometries)

    @cached_property
    def _geometries(self) -> tuple[tuple[int, Geometry], ...]:
        """(index, geometry) of each obstacle with a mesh or point geometry: none in a world of
        primitives, whose packing then loops over nothing."""
        return tuple((i, g) for i, g in enumerate(self.geometry) if g is not None)

    @cached_property
    def packed(self) -> Packed:
        """The world as the compiled distance kernels take it, built once per set: a tuple
        ``(rows, nodes, prims)`` of read-only C-contiguous float arrays.

        ``rows`` (M, PACKED_COLUMNS): one row per obstacle (layout: the ``_CENTRE``... column
        offsets); ``nodes`` (K, 8) and ``prims`` (P, 3): the hierarchies and primitives of every
        mesh and point cloud (:mod:`estrip_core.bvh`), shared with the obstacles' geometry when
        there is one (no copy per pose) and concatenated once per combination otherwise.
        """
        out = np.empty((self.count, PACKED_COLUMNS))
        f64 = np.float64
        _pack_rows(
            np.ascontiguousarray(self.centre, dtype=f64), np.ascontiguousarray(self.rot, dtype=f64),
            np.ascontiguousarray(self.radius, dtype=f64), np.ascontiguousarray(self.half, dtype=f64),
            np.ascontiguousarray(self.half_length, dtype=f64), np.ascontiguousarray(self.kind, dtype=np.int64),
            out,
        )  # fmt: skip
        nodes, prims, node0, prim0 = _concatenated(tuple(g for _, g in self._geometries))
        for k, (i, g) in enumerate(self._geometries):
            out[i, _HALF:_HALF_LENGTH] = node0[k], prim0[k], g.stride
            out[i, _HALF_LENGTH] = 0.0
            out[i, _BOUND] = g.bound + (POINT_RADIUS_FACTOR * self.radius[i] if g.kind == "points" else 0.0)
            if g.kind == "points":
                out[i, _RADIUS] = POINT_RADIUS_FACTOR * self.radius[i]
        out.setflags(write=False)
        return out, nodes, prims

    @property
    def finite(self) -> bool:
        """True when every pose and dimension is finite (the geometry is checked when it is read)."""
        return bool(np.isfinite(self.packed[0]).all())

    def coal_geometry(self, i: int):
        """coal's shape of obstacle i, in its frame; None for a point cloud (a BVH of 100 000
        point balls is too slow to build per world: the spine clearance covers it)."""
        import coal

        shape = SHAPES[int(self.kind[i])]
        if shape == "sphere":
            return coal.Sphere(float(self.radius[i]))
        if shape == "box":
            return coal.Box(*(2.0 * self.half[i]))
        if shape == "capsule":
            return coal.Capsule(float(self.radius[i]), float(2.0 * self.half_length[i]))
        if shape == "cylinder":
            return coal.Cylinder(float(self.radius[i]), float(2.0 * self.half_length[i]))
        g = self.geometry_of(i)
        if g is None:
            raise ValueError(f"obstacle {i} ({shape}) has no coal geometry")
        return g.coal

    @staticmethod
    def from_obstacles(obstacles: list[Obstacle] | tuple[Obstacle, ...], t: float = 0.0) -> ObstacleSet:
        """Arrays of ``obstacles`` at time ``t`` [s]."""
        obstacles = list(obstacles)
        M = len(obstacles)
        centre = np.zeros((M, 3))
        rot = np.zeros((M, 3, 3))
        for i, o in enumerate(obstacles):
            centre[i] = o.position_at(t)
            rot[i] = wxyz_to_matrix(o.wxyz)
        arrays: dict[str, Any] = {
            "names": tuple(o.name for o in obstacles),
            "kind": np.array([SHAPES.index(o.shape) for o in obstacles], dtype=int),
            "centre": centre,
            "rot": rot,
            "radius": np.array([o.radius if o.shape not in ("box", "mesh") else 0.0 for o in obstacles]),
            "half": np.array([o.size / 2 if o.shape == "box" else np.zeros(3) for o in obstacles]).reshape(M, 3),
            "half_length": np.array([o.length / 2 if o.shape in ("capsule", "cylinder") else 0.0 for o in obstacles]),
            "geometry": tuple(o.geometry for o in obstacles),
        }
        for v in arrays.values():
            if isinstance(v, np.ndarray):
                v.setflags(write=False)
        return ObstacleSet(**arrays)

    def drift_from(self, other: ObstacleSet) -> np.ndarray | None:
        """How far [m] any point of each obstacle may be from where it was in ``other``, shape (M,);
        None when ``other`` is not the same obstacles at other poses (:meth:`_same_bodies`).

        A point at ``x`` in an obstacle's frame (``|x| <= b``, the bounding radius) moves by
        ``|dc + dR x| <= |dc| + |dR|_F b``; so every distance to the obstacle changed by at most
        that, and a clearance known in ``other`` less it is a lower bound in this world.
        """
        if other is self:
            return np.zeros(self.count)
        memo = self.__dict__.get("_drift")  # (weak reference to other, its drift): every
        if memo is not None and memo[0]() is other:  # certificate of an update asks for it
            return memo[1]
        drift = None
        if self._same_bodies(other):
            dc, dR = self.centre - other.centre, (self.rot - other.rot).reshape(self.count, 9)
            turn = np.sqrt(np.einsum("ij,ij->i", dR, dR))
            drift = np.sqrt(np.einsum("ij,ij->i", dc, dc)) + turn * self.packed[0][:, _BOUND]  # bounding radii
            drift.setflags(write=False)
        # Weakly: a world holding the one before it would keep every earlier world alive.
        self.__dict__["_drift"] = (weakref.ref(other), drift)
        return drift

    def _same_bodies(self, other: ObstacleSet) -> bool:
        """The same obstacles, wherever they are: names, shapes, dimensions and geometries."""
        if other.names != self.names:
            return False
        mine, theirs = self._geometries, other._geometries
        if len(mine) != len(theirs) or any(i != j or g is not h for (i, g), (j, h) in zip(mine, theirs, strict=True)):
            return False
        return bool(np.array_equal(other._dimensions, self._dimensions))

    @cached_property
    def _dimensions(self) -> np.ndarray:
        """Each obstacle's shape and dimensions, (M, 6): kind, radius, half extents, half length."""
        return np.column_stack([self.kind, self.radius, self.half, self.half_length])

    def same_as(self, other: ObstacleSet | None) -> bool:
        """True when ``other`` describes exactly the same world (for caching)."""
        if other is self:
            return True
        if other is None or not self._same_bodies(other):
            return False
        return bool(np.array_equal(other.centre, self.centre) and np.array_equal(other.rot, self.rot))


_EMPTY_NODES = np.zeros((0, NODE_COLUMNS))
_EMPTY_PRIMS = np.zeros((0, 3))
for _a in (_EMPTY_NODES, _EMPTY_PRIMS):
    _a.setflags(write=False)


@jit
def _pack_rows(centre, rot, radius, half, half_length, kind, out):
    """The primitives' columns of :attr:`ObstacleSet.packed` rows, out (M, PACKED_COLUMNS), with
    each bounding radius (:attr:`ObstacleSet.bounding_radius`): one compiled pass instead of
    ~20 small array operations (~12 us a world, and a moving obstacle makes a world an update)."""
    for i in range(out.shape[0]):
        for k in range(3):
            out[i, _CENTRE + k] = centre[i, k]
            out[i, _HALF + k] = half[i, k]
            for j in range(3):
                out[i, _ROT + 3 * k + j] = rot[i, k, j]
        r, l = radius[i], half_length[i]
        h0, h1, h2 = half[i, 0], half[i, 1], half[i, 2]
        ends = r + l if kind[i] == CAPSULE else math.sqrt(r * r + l * l)
        out[i, _RADIUS] = r
        out[i, _HALF_LENGTH] = l
        out[i, _BOUND] = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2) + ends
        out[i, _KIND] = kind[i]


@functools.lru_cache(maxsize=8)
def _concatenated(geoms: tuple[Geometry, ...]) -> tuple[np.ndarray, np.ndarray, list[int], list[int]]:
    """The nodes and primitives of ``geoms`` in one pair of arrays, with each one's first node and
    first primitive row. One geometry is used as it is; several are concatenated once (cached:
    a world that only moves its meshes reuses the arrays)."""
    if not geoms:
        return _EMPTY_NODES, _EMPTY_PRIMS, [], []
    if len(geoms) == 1:
        return geoms[0].nodes, geoms[0].prims, [0], [0]
    node0 = np.cumsum([0] + [len(g.nodes) for g in geoms])[:-1].tolist()
    prim0 = np.cumsum([0] + [len(g.prims) for g in geoms])[:-1].tolist()
    nodes = np.concatenate([g.nodes for g in geoms])
    prims = np.concatenate([g.prims for g in geoms])
    nodes.setflags(write=False)
    prims.setflags(write=False)
    return nodes, prims, node0, prim0
