"""Mesh and point-cloud geometry of obstacles: files read in memory, and their hierarchies.

A :class:`Geometry` is the heavy, immutable part of a ``mesh`` or ``points`` obstacle: its
vertices in the obstacle's frame (scaled) and the bounding volume hierarchy the distance kernels
query (:mod:`estrip_core.bvh`). It is built once per file (and scale) and shared by every pose
of the obstacle: moving a mesh copies nothing.

Files are read whole into memory with a size cap and parsed from there (trimesh for STL, OBJ,
PLY and GLB, numpy for ``.npy``), so a parser never opens a second file a mesh refers to (an
OBJ's material library, a glTF's buffers).
"""

from __future__ import annotations

import functools
import io
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from .bvh import LEAF_SIZE, build
from .errors import SceneError, shown

#: A mesh or point file larger than this is refused unread [bytes] (as scene files).
MAX_FILE_BYTES = 16 * 1024 * 1024
#: At most this many triangles or points in one obstacle.
MAX_PRIMITIVES = 4_000_000
#: Vertices at most this far from the obstacle's origin [m] (as scene lengths).
LENGTH_LIMIT = 1e3

MESH_SUFFIXES = (".stl", ".obj", ".ply", ".glb")
POINTS_SUFFIXES = (".npy", ".ply")


@dataclass(frozen=True, eq=False)
class Geometry:
    """A triangle surface or a point set in its obstacle's frame, with its hierarchy.

    Attributes:
        kind: ``"mesh"`` or ``"points"``.
        vertices: mesh vertices (scaled) or the points [m], shape (V, 3).
        faces: triangle vertex indices, shape (F, 3) (empty for points).
        nodes: the hierarchy, shape (K, 8) (:mod:`estrip_core.bvh`).
        prims: primitives in hierarchy order: three corner rows per triangle, one row per point,
            shape (P, 3) [m].
        source: the file it was read from (absolute path), or ``"inline"``.
    """

    kind: str
    vertices: np.ndarray
    faces: np.ndarray
    nodes: np.ndarray
    prims: np.ndarray
    source: str

    @property
    def stride(self) -> int:
        """Rows of ``prims`` per primitive: 3 for a triangle, 1 for a point."""
        return 3 if self.kind == "mesh" else 1

    @cached_property
    def bound(self) -> float:
        """Largest distance of a vertex from the obstacle's origin [m]."""
        return float(np.sqrt((self.vertices**2).sum(axis=1).max()))

    @property
    def count(self) -> int:
        """Triangles or points."""
        return len(self.faces) if self.kind == "mesh" else len(self.vertices)

    @cached_property
    def coal(self):
        """coal's geometry of it (a BVH surface; for points, None: see :meth:`ObstacleSet.coal_geometry`)."""
        if self.kind != "mesh":
            return None
        import coal

        m = coal.BVHModelOBBRSS()
        m.beginModel(len(self.faces), len(self.vertices))
        m.addVertices(np.ascontiguousarray(self.vertices, dtype=np.float64))
        m.addTriangles(np.ascontiguousarray(self.faces, dtype=np.int64))
        m.endModel()
        return m


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _checked_vertices(what: str, v: np.ndarray) -> np.ndarray:
    if v.ndim != 2 or v.shape[1] != 3:
        raise SceneError(f"{what} must be an N x 3 array, got shape {v.shape}")
    if len(v) == 0:
        raise SceneError(f"{what} is empty")
    if len(v) > MAX_PRIMITIVES:
        raise SceneError(f"{what} has {len(v)} points, more than {MAX_PRIMITIVES}")
    if not np.isfinite(v).all():
        raise SceneError(f"{what} has a coordinate that is not finite")
    if np.abs(v).max() > LENGTH_LIMIT:
        raise SceneError(f"{what} reaches {np.abs(v).max():.3g} m from its origin, more than {LENGTH_LIMIT:g} m")
    return v


def mesh_geometry(vertices: np.ndarray, faces: np.ndarray, source: str = "inline") -> Geometry:
    """The geometry of a triangle surface.

    Args:
        vertices: [m], shape (V, 3), in the obstacle's frame.
        faces: vertex indices, shape (F, 3).
    """
    what = f"mesh {shown(source)}"
    v = _checked_vertices(what, np.array(vertices, dtype=np.float64))  # a copy: it is frozen below
    f = np.array(faces)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.issubdtype(f.dtype, np.integer):
        raise SceneError(f"{what} has no triangles")
    if len(f) > MAX_PRIMITIVES:
        raise SceneError(f"{what} has {len(f)} triangles, more than {MAX_PRIMITIVES}")
    if f.min() < 0 or f.max() >= len(v):
        raise SceneError(f"{what} has a triangle whose vertex index is out of range")
    f = f.astype(np.int64)
    corners = v[f]  # (F, 3, 3)
    nodes, order = build(corners.min(axis=1), corners.max(axis=1), LEAF_SIZE)
    prims = corners[order].reshape(-1, 3)
    return Geometry("mesh", _frozen(v), _frozen(f), _frozen(nodes), _frozen(prims), source)


def points_geometry(points: np.ndarray, source: str = "inline") -> Geometry:
    """The geometry of a point set, shape (N, 3) [m] in the obstacle's frame."""
    p = _checked_vertices(f"points {shown(source)}", np.array(points, dtype=np.float64))  # a copy, frozen below
    nodes, order = build(p, p, LEAF_SIZE)
    no_faces = np.zeros((0, 3), np.int64)
    return Geometry("points", _frozen(p), _frozen(no_faces), _frozen(nodes), _frozen(p[order]), source)


def read_capped(path: Path, what: str) -> bytes:
    """The bytes of ``path``, refusing files over :data:`MAX_FILE_BYTES` unread."""
    try:
        with path.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except (OSError, ValueError) as exc:
        raise SceneError(f"cannot read {what} {shown(str(path))}: {getattr(exc, 'strerror', None) or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise SceneError(f"{what} {shown(path.name)}: larger than {MAX_FILE_BYTES // 2**20} MiB")
    return data


def _stamp(path: Path) -> tuple[str, int, int]:
    """(absolute path, mtime, size): a cache key that changes when the file does."""
    try:
        st = path.stat()
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte in the name
        raise SceneError(f"cannot read {shown(str(path))}: {getattr(exc, 'strerror', None) or exc}") from None
    return os.path.abspath(path), st.st_mtime_ns, st.st_size


def _trimesh_load(data: bytes, suffix: str, name: str, force: str | None):
    import trimesh

    try:
        return trimesh.load(io.BytesIO(data), file_type=suffix.lstrip("."), force=force)
    except Exception as exc:  # noqa: BLE001 - a third-party parser on user bytes raises anything
        detail = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
        raise SceneError(f"{name}: not a readable {suffix} file ({detail})") from None


def load_mesh(path: str | Path, scale: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> Geometry:
    """The surface of a mesh file (STL, OBJ, PLY, GLB; a GLB's meshes are merged with their
    transforms), its vertices multiplied by ``scale`` (x, y, z). Cached per file and scale."""
    return _load_mesh(*_stamp(Path(path)), tuple(float(s) for s in scale))


@functools.lru_cache(maxsize=32)
def _load_mesh(path: str, _mtime: int, _size: int, scale: tuple[float, float, float]) -> Geometry:
    p = Path(path)
    name, suffix = shown(p.name), p.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise SceneError(f"mesh {name}: unknown format {shown(suffix)} (one of {', '.join(MESH_SUFFIXES)})")
    mesh = _trimesh_load(read_capped(p, "mesh"), suffix, name, "mesh")
    faces = getattr(mesh, "faces", None)
    if faces is None or len(faces) == 0:
        raise SceneError(f"mesh {name}: has no triangles")
    return mesh_geometry(np.asarray(mesh.vertices, dtype=np.float64) * np.asarray(scale), np.asarray(faces), path)


def load_points(path: str | Path) -> Geometry:
    """The points of a ``.npy`` (N x 3 numbers) or ``.ply`` (its vertices) file. Cached per file."""
    return _load_points(*_stamp(Path(path)))


@functools.lru_cache(maxsize=8)
def _load_points(path: str, _mtime: int, _size: int) -> Geometry:
    p = Path(path)
    name, suffix = shown(p.name), p.suffix.lower()
    if suffix not in POINTS_SUFFIXES:
        raise SceneError(f"points {name}: unknown format {shown(suffix)} (one of {', '.join(POINTS_SUFFIXES)})")
    data = read_capped(p, "points")
    if suffix == ".npy":
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise SceneError(f"points {name}: not a readable .npy file ({str(exc)[:120]})") from None
        if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise SceneError(f"points {name}: holds {arr.dtype} values, not numbers")
    else:
        arr = np.asarray(getattr(_trimesh_load(data, suffix, name, None), "vertices", np.zeros((0, 3))))
    return points_geometry(arr, path)
