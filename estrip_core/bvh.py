"""Bounding volume hierarchies over triangles or points, and lower bounds on distances through them.

Mesh and point-cloud obstacles (:mod:`estrip_core.meshes`) are too large to test primitive by
primitive: a hierarchy of axis-aligned boxes lets a query skip every box that cannot hold a
primitive nearer than the best found so far. The distances are *exact* point-triangle,
segment-triangle, point-point and segment-point distances at the leaves (Ericson, Real-Time
Collision Detection, 5.1.5 and 5.1.9); the one approximation is a *relative tolerance*: a box
whose distance is within a factor ``1 + tol`` of the best so far is not opened, and its box
distance enters the result instead. Every value returned is therefore a **lower bound** on the
true distance (never above it, which is what the certificates need) and at least
``true / (1 + tol)``.

Layout, shared by every geometry of a world (:attr:`~estrip_core.obstacles.ObstacleSet.packed`):

- ``nodes`` (K, 8): per node the box ``lo`` (3), ``hi`` (3), then ``first, count``: a leaf has
  ``count`` > 0 primitives starting at primitive ``first``; an inner node has ``count`` = 0 and
  its children at nodes ``first`` and ``first + 1``. Indices are relative to the geometry's
  first node and first primitive.
- ``prims`` (P, 3): a triangle is three consecutive rows (its corners), a point one row.
"""

from __future__ import annotations

import math

import numpy as np

from .closest import closest_on_triangle, segment_box_distance, segment_triangle
from .jit import jit
from .vec3 import axpy, clip01, dot, sub

#: Primitives per leaf (a few: one box test then costs about as much as its primitives).
LEAF_SIZE = 4
#: Columns of a node row.
NODE_COLUMNS = 8
#: Depth of the query stacks: median splits give a depth of log2(P / LEAF_SIZE) + 1, so this
#: holds hierarchies of far more primitives than a 16 MiB file can carry.
STACK = 96


@jit
def build(lo, hi, leaf_size):
    """Hierarchy over P primitives with boxes ``lo``, ``hi`` (P, 3) each: median splits of the
    primitive centres along the widest axis.

    Returns:
        (nodes (K, 8), order (P,)): the nodes, and the primitive order the leaves index (the
        caller stores its primitives in that order).
    """
    P = lo.shape[0]
    centre = 0.5 * (lo + hi)
    order = np.arange(P)
    nodes = np.zeros((max(2 * P, 1), NODE_COLUMNS))
    stack = np.empty((STACK, 3), dtype=np.int64)  # (node, start, end)
    stack[0, 0], stack[0, 1], stack[0, 2] = 0, 0, P
    top, count = 1, 1
    while top > 0:
        top -= 1
        n, s, e = stack[top, 0], stack[top, 1], stack[top, 2]
        for x in range(3):
            nodes[n, x] = np.inf
            nodes[n, 3 + x] = -np.inf
        for k in range(s, e):
            i = order[k]
            for x in range(3):
                nodes[n, x] = min(nodes[n, x], lo[i, x])
                nodes[n, 3 + x] = max(nodes[n, 3 + x], hi[i, x])
        if e - s <= leaf_size:
            nodes[n, 6], nodes[n, 7] = s, e - s
            continue
        axis, widest = 0, -1.0
        for x in range(3):
            c_lo, c_hi = np.inf, -np.inf
            for k in range(s, e):
                c_lo = min(c_lo, centre[order[k], x])
                c_hi = max(c_hi, centre[order[k], x])
            if c_hi - c_lo > widest:
                axis, widest = x, c_hi - c_lo
        idx = order[s:e].copy()
        keys = np.empty(e - s)
        for k in range(e - s):
            keys[k] = centre[idx[k], axis]
        order[s:e] = idx[np.argsort(keys, kind="mergesort")]  # stable: duplicates split by index too
        mid = (s + e) // 2
        nodes[n, 6], nodes[n, 7] = count, 0
        stack[top, 0], stack[top, 1], stack[top, 2] = count, s, mid
        stack[top + 1, 0], stack[top + 1, 1], stack[top + 1, 2] = count + 1, mid, e
        top += 2
        count += 2
    return nodes[:count].copy(), order


# -- boxes -------------------------------------------------------------------------------------
@jit
def _box_distance(nodes, n, q):
    """Distance of the point q to the box of node row n (0 inside)."""
    s = 0.0
    for x in range(3):
        e = max(nodes[n, x] - q[x], q[x] - nodes[n, 3 + x], 0.0)
        s += e * e
    return math.sqrt(s)


#: Subtracted from a node box's distance to a segment [m]: the closest point is found in closed
#: form, and its rounding may only make the bound lower, never higher.
BOX_ROUNDING = 1e-12


@jit
def _box_segment_bound(nodes, n, qa, qb):
    """A lower bound on the distance of the segment [qa, qb] to the box of node row n: the exact
    segment-box distance (:func:`closest.segment_box_distance`, 0 where they meet) less
    ``BOX_ROUNDING``. Exact rather than the bound of the two boxes': a segment passing a box
    diagonally is often far nearer the segment's box than the box itself, and every node opened
    in vain costs two more box tests, or a leaf's segment-triangle tests."""
    lo = (nodes[n, 0], nodes[n, 1], nodes[n, 2])
    hi = (nodes[n, 3], nodes[n, 4], nodes[n, 5])
    return segment_box_distance(qa, qb, lo, hi) - BOX_ROUNDING


@jit
def _prim(prims, k):
    return (prims[k, 0], prims[k, 1], prims[k, 2])


# -- queries ------------------------------------------------------------------------------------
@jit
def point_bound(nodes, prims, node0, prim0, stride, q, best, tol, offset):
    """Lower bound on the distance of the point q to one geometry's primitives less ``offset``
    (a point cloud's radius: the distance to its balls), or ``best`` when none is nearer than that
    (an upper bound the caller already has, e.g. another obstacle's).

    Args:
        node0, prim0: the geometry's first node and first primitive row.
        stride: rows per primitive: 3 for triangles, 1 for points.
        q: the query in the geometry's frame.
        tol: relative tolerance (module docstring) on the distance less ``offset``; 0 resolves
            the exact distance.
    """
    stack = np.empty((STACK, 2))  # (node, its box distance): one allocation per query
    stack[0, 0], stack[0, 1] = 0.0, _box_distance(nodes, node0, q) - offset
    top = 1
    skipped = np.inf
    while top > 0:
        top -= 1
        n, dn = int(stack[top, 0]), stack[top, 1]
        if dn >= best:
            continue
        if dn * (1.0 + tol) >= best:  # could improve on best by less than the tolerance
            skipped = min(skipped, dn)
            continue
        row = node0 + n
        first, count = int(nodes[row, 6]), int(nodes[row, 7])
        if count > 0:
            for k in range(first, first + count):
                r = prim0 + stride * k
                if stride == 3:
                    x = closest_on_triangle(q, _prim(prims, r), _prim(prims, r + 1), _prim(prims, r + 2))
                else:
                    x = _prim(prims, r)
                v = sub(q, x)
                best = min(best, math.sqrt(dot(v, v)) - offset)
            continue
        dl = _box_distance(nodes, node0 + first, q) - offset
        dr = _box_distance(nodes, node0 + first + 1, q) - offset
        near, far, d_near, d_far = first, first + 1, dl, dr
        if dr < dl:
            near, far, d_near, d_far = first + 1, first, dr, dl
        if top + 2 > STACK:  # cannot happen for median-split trees; stay a lower bound if it did
            skipped = min(skipped, dn)
            continue
        stack[top, 0], stack[top, 1] = far, d_far
        stack[top + 1, 0], stack[top + 1, 1] = near, d_near
        top += 2
    return min(best, skipped)


@jit
def segment_bound(nodes, prims, node0, prim0, stride, qa, qb, best, tol, offset):
    """Lower bound on the distance of the segment [qa, qb] to one geometry's primitives less
    ``offset`` (as :func:`point_bound`), with the segment parameter and the primitive point of the
    nearest pair found.

    Returns:
        (distance, t, closest, found): ``found`` is False when no primitive was nearer than
        ``best`` (then ``t`` and ``closest`` mean nothing and ``distance`` >= ``best``).
    """
    stack = np.empty((STACK, 2))
    stack[0, 0], stack[0, 1] = 0.0, _box_segment_bound(nodes, node0, qa, qb) - offset
    top = 1
    skipped = np.inf
    found = False
    best_t, best_x = 0.0, qa
    ab = sub(qb, qa)
    while top > 0:
        top -= 1
        n, dn = int(stack[top, 0]), stack[top, 1]
        if dn >= best:
            continue
        if dn * (1.0 + tol) >= best:
            skipped = min(skipped, dn)
            continue
        row = node0 + n
        first, count = int(nodes[row, 6]), int(nodes[row, 7])
        if count > 0:
            for k in range(first, first + count):
                r = prim0 + stride * k
                if stride == 3:
                    d, t, x = segment_triangle(qa, qb, _prim(prims, r), _prim(prims, r + 1), _prim(prims, r + 2))
                else:
                    x = _prim(prims, r)
                    L2 = dot(ab, ab)
                    t = clip01(dot(sub(x, qa), ab) / L2) if L2 > 1e-30 else 0.0
                    v = sub(axpy(t, ab, qa), x)
                    d = math.sqrt(dot(v, v))
                d -= offset
                if d < best:
                    best, best_t, best_x, found = d, t, x, True
            continue
        dl = _box_segment_bound(nodes, node0 + first, qa, qb) - offset
        dr = _box_segment_bound(nodes, node0 + first + 1, qa, qb) - offset
        near, far, d_near, d_far = first, first + 1, dl, dr
        if dr < dl:
            near, far, d_near, d_far = first + 1, first, dr, dl
        if top + 2 > STACK:
            skipped = min(skipped, dn)
            continue
        stack[top, 0], stack[top, 1] = far, d_far
        stack[top + 1, 0], stack[top + 1, 1] = near, d_near
        top += 2
    return min(best, skipped), best_t, best_x, found
