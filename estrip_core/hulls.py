"""Protective hulls and the connectedness of consecutive hulls (paper §2.3–2.4).

A *bubble* is the ball of free space around a point ``c`` of a spine, of radius
``rho(c)``, the distance from ``c`` to the nearest obstacle. The protective hull of a body is a
set of bubbles centred on its spine: at level L the spine is cut into 2**L cells of half-length
``h = l / 2**(L+1)`` with a bubble at each cell centre. Few bubbles where clearance is large,
more near obstacles: each body uses the coarsest level that certifies it.

Connectedness, soundly, including rotation. Let the configurations q_i, q_j be joined by the
straight joint-space motion q(s), s in [0, 1] (what a controller interpolating the strip does).
A spine end p moves along a curve of length at most L = C @ |q_j - q_i| (chain-length bound,
:func:`kinematics.motion_bound_coefficients`); at every s its distance to the point
``m_s = (1-s) p0 + s p1`` of the chord between its end positions is then at most
``delta = sqrt(L**2 - c**2) / 2`` (c the chord length), because
``(1-s)|x-p0|**2 + s|x-p1|**2 = |x-m_s|**2 + s(1-s)c**2`` with ``|x-p0| <= sL``, ``|x-p1| <= (1-s)L``.
So at every s the body lies within ``r + delta`` of the bilinear patch swept by the straight
interpolation of its spine ends. A point of that patch at cell k is within
``h + s D_k`` of the bubble centre c_i,k and within ``h + (1-s) D_k`` of c_j,k
(D_k = |c_j,k - c_i,k|); because rho is 1-Lipschitz, the body is free for every s when

    rho_i,k + rho_j,k - D_k > 2 (r + delta + h)         for every cell k,

which is the elastic-band condition "consecutive bubbles overlap", in the workspace. With
delta = 0 and D_k = 0 it reduces to the single-configuration test rho_k > r + h.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from .distance import CLEARANCE_TOLERANCE, SpineDistances, clearance, nearest_less, nearest_obstacle, spine_distances
from .jit import jit
from .obstacles import ObstacleSet
from .vec3 import at, axpy, sub

#: Finest bubble level: 2**MAX_LEVEL bubbles per spine.
MAX_LEVEL = 4


def rotation_bound(arc_length: np.ndarray, chord: np.ndarray) -> np.ndarray:
    """Largest distance of a point's true path at s from the chord point at s, ``sqrt(L^2 - c^2) / 2`` [m].

    Args:
        arc_length: upper bound L on the path length [m], any shape.
        chord: distance c between the path's ends [m], same shape.
    """
    return 0.5 * np.sqrt(np.maximum(arc_length * arc_length - chord * chord, 0.0))


@dataclass(frozen=True)
class Bubbles:
    """Bubbles of a strip's protective hulls, flattened.

    Attributes:
        centre: bubble centres [m], shape (n_b, 3).
        radius: free-space radius rho [m] (+inf without obstacles), shape (n_b,).
        config: index of the configuration each bubble belongs to, shape (n_b,).
        spine: index of the spine each bubble is on, shape (n_b,).
    """

    centre: np.ndarray
    radius: np.ndarray
    config: np.ndarray
    spine: np.ndarray


def _offset(L: int) -> int:
    """Column of level L's first bubble in the radius store: levels 0..L-1 hold 2**L - 1."""
    return 2**L - 1


@jit
def _radii(A, B, obs, c, s, L, store):
    """Store the level-L bubble radii of spine s in configuration c (kernels not in the hot
    loop; :func:`_connected_kernel` does the same inline: an array-passing call costs ~30 ns)."""
    a, b = at(A, c, s), at(B, c, s)
    cells = 1 << L
    for k in range(cells):
        store[c, s, cells - 1 + k] = clearance(obs, axpy((k + 0.5) / cells, sub(b, a), a))


@jit
def _radii_kernel(A, B, obs, ci, si, L, store, level):
    for k in range(ci.shape[0]):
        c, s = ci[k], si[k]
        level[c, s] = max(level[c, s], L)
        if math.isnan(store[c, s, (1 << L) - 1]):
            _radii(A, B, obs, c, s, L, store)


@jit
def _hopeless(rho_i, rho_j, slack, h, need0, h_min):
    """No finer level can certify a cell that failed at half-length ``h``: its sub-cells' test
    ``rho'_i + rho'_j - D' > need0 + 2 h'`` cannot hold for any h' >= h_min.

    A sub-cell centre is within ``h - h'`` of the cell's, in both configurations, so
    ``rho' <= rho_true + (h - h')`` (rho is 1-Lipschitz), ``D' >= D - 2 (h - h')``, and a stored
    radius is a lower bound within the tolerance: ``rho_true <= rho + tol max(rho, 0)``
    (:data:`distance.CLEARANCE_TOLERANCE`). So the sub-cells' left side is at most
    ``slack + tol (rho_i+ + rho_j+) + 4 (h - h')``, below ``need0 + 2 h'`` for every h' >= h_min
    when it is below at h_min. Skipping such levels changes no answer, only the work (the exact
    test follows, as it would have after the finest level); were the bound ever wrong, a
    skipped level could only make the certificate more conservative, never less.
    """
    bound = slack + CLEARANCE_TOLERANCE * (max(rho_i, 0.0) + max(rho_j, 0.0)) + 4.0 * h
    return bound <= need0 + 6.0 * h_min


@jit
def _connected_kernel(A, B, r, length, obs, i, j, delta, margin, max_level, store, level, settled, certified, ok_pair):
    """Condition (2) for every pair (i[p], j[p]) and spine, coarsest level first.

    ``certified[p, s]``: the level that certified spine s of pair p, -1 where none did, and
    ``max_level + 1`` where ``settled[p, s]`` said another test had (no bubble computed);
    ``ok_pair[p]``: whether every spine of pair p was certified.
    """
    for p in range(i.shape[0]):
        ci, cj = i[p], j[p]
        ok_pair[p] = True
        for s in range(A.shape[1]):
            certified[p, s] = -1
            if settled[p, s]:
                certified[p, s] = max_level + 1
                continue
            for L in range(max_level + 1):
                cells = 1 << L
                first = cells - 1
                for c in (ci, cj):
                    level[c, s] = max(level[c, s], L)
                    if math.isnan(store[c, s, first]):  # computed once, when first needed
                        a, b = at(A, c, s), at(B, c, s)
                        for k in range(cells):
                            store[c, s, first + k] = clearance(obs, axpy((k + 0.5) / cells, sub(b, a), a))
                h, h_min = length[s] / 2 ** (L + 1), length[s] / 2 ** (max_level + 1)
                need = 2.0 * (r[s] + delta[p, s] + h + margin)
                ok = True
                hopeless = False
                for k in range(cells):
                    tau = (k + 0.5) / cells
                    D2 = 0.0
                    for x in range(3):
                        dA = A[cj, s, x] - A[ci, s, x]
                        dB = B[cj, s, x] - B[ci, s, x]
                        D2 += (dA + tau * (dB - dA)) ** 2
                    rho_i, rho_j = store[ci, s, first + k], store[cj, s, first + k]
                    slack = rho_i + rho_j - math.sqrt(D2)
                    if not (slack > need):
                        ok = False
                        hopeless = _hopeless(rho_i, rho_j, slack, h, need - 2.0 * h, h_min)
                        break
                if ok:
                    certified[p, s] = L
                    break
                if hopeless:
                    break
            if certified[p, s] < 0:
                ok_pair[p] = False


@jit
def _bubbles_kernel(A, B, obs, max_level, store, level, centre, radius, config, spine):
    """Fill the flattened bubbles: by configuration, then level, then spine, then cell."""
    b = 0
    for c in range(A.shape[0]):
        for L in range(max_level + 1):
            cells = 1 << L
            for s in range(A.shape[1]):
                if level[c, s] != L:
                    continue
                if math.isnan(store[c, s, cells - 1]):
                    _radii(A, B, obs, c, s, L, store)
                for k in range(cells):
                    tau = (k + 0.5) / cells
                    for x in range(3):
                        centre[b, x] = A[c, s, x] + tau * (B[c, s, x] - A[c, s, x])
                    radius[b], config[b], spine[b] = store[c, s, cells - 1 + k], c, s
                    b += 1


@jit
def _carried_kernel(pu, pA, pB, pcap, pdone, u, A, B, drift, out):
    """:meth:`ProtectiveHulls.carried_bound`: out[c, s] from the row of parameter u[c]."""
    n0 = pu.shape[0]
    for c in range(u.shape[0]):
        k = min(np.searchsorted(pu, u[c]), n0 - 1) if n0 else 0
        ok = n0 > 0 and pu[k] == u[c] and pdone[k]
        for s in range(A.shape[1]):
            if not ok:
                out[c, s] = np.nan
                continue
            da = db = 0.0
            for x in range(3):
                da += (A[c, s, x] - pA[k, s, x]) ** 2
                db += (B[c, s, x] - pB[k, s, x]) ** 2
            # No bound from a NaN clearance or drift, nor for a NaN end (max would drop it).
            move = math.sqrt(max(da, db)) if not math.isnan(da + db) else np.nan
            out[c, s] = nearest_less(pcap, k, s, drift) - move


#: The per-configuration arrays of the capsule distances (:meth:`ProtectiveHulls.capsules`).
_CAPSULE_ROWS = ("_cap", "_cap_min", "_cap_normal", "_cap_point", "_cap_done", "_cap_known")
#: What stands for them in hulls that keep none (read-only: nothing may write there).
_NONE, _NONE_BOOL = np.zeros(0), np.zeros(0, dtype=bool)
_NONE.setflags(write=False)
_NONE_BOOL.setflags(write=False)


def grown(a: np.ndarray, rows: int) -> np.ndarray:
    """``a`` with room for at least ``rows`` rows (its capacity doubled when short; rows kept)."""
    if len(a) >= rows:
        return a
    out = np.empty((max(rows, 2 * len(a)), *a.shape[1:]), dtype=a.dtype)
    out[: len(a)] = a
    return out


class ProtectiveHulls:
    """Lazily refined protective hulls of n configurations (spine ends A, B of shape (n, S, 3)).

    Bubble radii are computed on demand, level by level, only where a coarser level did not
    certify, and at most once per (configuration, spine, level). Configurations can be appended
    (:meth:`append`, for inserted midpoints): the rows are physical, in the order they came; a
    certificate keeps the order of the strip separately.

    The spine capsules' distances to every obstacle (:func:`distance.spine_distances`, exact up
    to ``capsule_margin``; None: not used) are kept too, computed once per configuration when
    first asked for (:meth:`capsules`): they are the certificate's cheapest motion test and the
    forces' input for the strip adopted, one computation for both.
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        radius: np.ndarray,
        obstacles: ObstacleSet,
        max_level: int = MAX_LEVEL,
        capsule_margin: float | None = None,
        capsule_known: np.ndarray | None = None,
        length: np.ndarray | None = None,
    ):
        self._A, self._B = np.array(A, dtype=np.float64), np.array(B, dtype=np.float64)
        self.r = np.ascontiguousarray(radius, dtype=np.float64)
        self.obstacles = obstacles
        self.max_level = max_level
        # (S,) [m], rigid: the same in every configuration (a certifier gives its robot's, read
        # once, instead of a norm per hull set)
        self.length = np.linalg.norm(self._B[0] - self._A[0], axis=-1) if length is None else length
        n, S = A.shape[:2]
        self.n = n
        # Bubble radii of every level, level L in columns _offset(L) .. _offset(L + 1) - 1 (NaN: not computed).
        self._store = np.full((n, S, _offset(max_level + 1)), np.nan)
        self._level = np.zeros((n, S), dtype=np.int64)  # finest level requested per (config, spine), for display
        self._exact = np.full((n, S), np.nan)
        self.capsule_margin = capsule_margin
        if capsule_margin is None:  # none kept (and nothing allocated: hulls are made every update)
            self._cap = self._cap_min = self._cap_normal = self._cap_point = self._cap_known = _NONE
            self._cap_done = _NONE_BOOL
            return
        M = obstacles.count
        self._cap = np.full((n, S, M), np.nan)  # capsule clearances [m] (NaN row: not computed)
        self._cap_min = np.full((n, S), np.nan)  # their minimum over the obstacles [m]
        self._cap_normal = np.zeros((n, S, M, 3))
        self._cap_point = np.zeros((n, S, M, 3))
        self._cap_done = np.zeros(n, dtype=bool)
        # A lower bound on each capsule's clearance known beforehand (NaN: none): one beyond the
        # margin resolves no obstacle (:func:`distance.spine_distances`, ``known``).
        known = np.full((n, S), np.nan) if capsule_known is None else capsule_known
        self._cap_known = np.array(known, dtype=np.float64)

    @property
    def A(self) -> np.ndarray:
        """Spine starts [m], shape (n, S, 3)."""
        return self._A[: self.n]

    @property
    def B(self) -> np.ndarray:
        """Spine ends [m], shape (n, S, 3)."""
        return self._B[: self.n]

    @property
    def level(self) -> np.ndarray:
        """The finest bubble level requested per (configuration, spine), shape (n, S) (for display)."""
        return self._level[: self.n]

    @property
    def exact(self) -> np.ndarray:
        """Exact clearance [m] of each body, where the certificate asked for it (NaN: not
        computed), shape (n, S); written in place."""
        return self._exact[: self.n]

    def append(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """Add the hulls of k more configurations (spine ends (k, S, 3)); returns their rows (k,)."""
        k, n = len(A), self.n
        for name in ("_A", "_B", "_store", "_level", "_exact", *self._capsule_rows):
            setattr(self, name, grown(getattr(self, name), n + k))
        self._A[n : n + k], self._B[n : n + k] = A, B
        self._store[n : n + k] = np.nan
        self._level[n : n + k] = 0
        self._exact[n : n + k] = np.nan
        if self.capsule_margin is not None:
            self._cap_done[n : n + k] = False
            self._cap_known[n : n + k] = np.nan
        self.n = n + k
        return np.arange(n, n + k)

    def take(self, idx: np.ndarray) -> ProtectiveHulls:
        """The hulls of configurations ``idx`` only, with every bubble already computed."""
        out = ProtectiveHulls(
            self.A[idx], self.B[idx], self.r, self.obstacles, self.max_level, self.capsule_margin, length=self.length
        )
        out._store = self._store[: self.n][idx]
        out._level = self.level[idx]
        out._exact = self.exact[idx]
        for name in self._capsule_rows:
            setattr(out, name, getattr(self, name)[: self.n][idx])
        return out

    def moved(self, rows: np.ndarray, A: np.ndarray, B: np.ndarray) -> ProtectiveHulls:
        """A copy in which configurations ``rows`` (k,) have new spine ends ``A``, ``B`` (k, S, 3)
        and no bubbles yet; the other configurations keep every bubble computed so far (a
        bubble's radius depends on its own configuration only)."""
        out = self.take(np.arange(self.n))
        out._A[rows], out._B[rows] = A, B
        out._store[rows] = np.nan
        out._level[rows] = 0
        out._exact[rows] = np.nan
        if self.capsule_margin is not None:
            out._cap_done[rows] = False
            out._cap_known[rows] = np.nan
        return out

    @property
    def _capsule_rows(self) -> tuple[str, ...]:
        """The per-configuration arrays of the capsule distances, when these hulls keep them."""
        return _CAPSULE_ROWS if self.capsule_margin is not None else ()

    def _compute_capsules(self, rows: np.ndarray) -> None:
        """Compute the capsule distances of the configurations of ``rows`` that have none yet."""
        assert self.capsule_margin is not None, "these hulls keep no capsule distances"
        todo = np.unique(rows[~self._cap_done[rows]])
        if len(todo) == 0:
            return
        if self.obstacles.count:
            known = self._cap_known[todo]
            d = spine_distances(self.A[todo], self.B[todo], self.r, self.obstacles, self.capsule_margin, known)
            self._cap[todo], self._cap_normal[todo], self._cap_point[todo] = d.clearance, d.normal, d.point
            self._cap_min[todo] = nearest_obstacle(d.clearance)
        else:
            self._cap_min[todo] = np.inf
        self._cap_done[todo] = True

    def capsules(self) -> SpineDistances:
        """The capsule distances of every configuration, each computed once: exact up to
        ``capsule_margin``, a lower bound above it beyond (:func:`distance.spine_distances`)."""
        rows = np.arange(self.n)
        self._compute_capsules(rows)
        return SpineDistances(self._cap[: self.n], self._cap_normal[: self.n], self._cap_point[: self.n])

    def capsule_clearance(self, rows: np.ndarray) -> np.ndarray:
        """Each spine capsule's smallest clearance [m] in configurations ``rows`` (k,), shape
        (k, S): +inf without obstacles; a lower bound on its body's (the capsule encloses it)."""
        rows = np.asarray(rows, dtype=np.int64)
        self._compute_capsules(rows)
        return self._cap_min[rows]

    def carried_bound(
        self, params: np.ndarray, u: np.ndarray, A: np.ndarray, B: np.ndarray, drift: np.ndarray
    ) -> np.ndarray:
        """A lower bound [m] on the capsule clearances of configurations at path parameters ``u``
        (k,) with spine ends ``A``, ``B`` (k, S, 3), from these hulls' configurations of the same
        parameter (``params`` (n,), theirs, increasing) in a world whose obstacles each moved by
        at most ``drift`` (M,) [m] since (:meth:`obstacles.ObstacleSet.drift_from`), shape (k, S);
        NaN where no configuration here has that parameter or its capsule distances.

        Each point of a moved spine is within ``max(|dA|, |dB|)`` of the point at the same
        fraction of the old one, the radius is the same, and every point of an obstacle is within
        its drift of where it was: a clearance falls by at most their sum. From one update to the
        next the spines move by millimetres, so a capsule that was well beyond the margin is
        known to be beyond it without a query (against a mesh or a point cloud, a hierarchy
        descent per capsule and obstacle). Sound whichever row a parameter matches: the bound
        is that row's clearance less how far its spines actually moved. One compiled pass (the
        same in numpy took 70 us an update on so101_shelf, as much as it spared).
        """
        assert self.capsule_margin is not None, "these hulls keep no capsule distances"
        assert len(params) == self.n, "one path parameter per configuration of these hulls"
        out = np.empty(A.shape[:2])
        _carried_kernel(
            np.ascontiguousarray(params, dtype=np.float64), self.A, self.B, self._cap[: self.n],
            self._cap_done[: self.n], np.ascontiguousarray(u, dtype=np.float64), A, B,
            np.ascontiguousarray(drift, dtype=np.float64), out,
        )  # fmt: skip
        return out

    def clearance_bound(self) -> np.ndarray:
        """A lower bound on each spine capsule's clearance to every obstacle [m], shape (n, S),
        from its level-0 bubble (NaN where that was not computed): the bubble is centred on the
        spine's midpoint, every point of the capsule lies within ``l/2 + r`` of it, and rho is
        1-Lipschitz (a mesh's or cloud's radius a lower bound already), so the capsule's
        distance to every obstacle is at least ``rho - l/2 - r``. Free to read: a certificate
        computes that bubble for every configuration it tests against primitives."""
        return self._store[: self.n, :, 0] - 0.5 * self.length[None, :] - self.r[None, :]

    @staticmethod
    def _tau(L: int) -> np.ndarray:
        return (np.arange(2**L) + 0.5) / 2**L

    def centres(self, L: int, ci: np.ndarray, si: np.ndarray) -> np.ndarray:
        """Bubble centres of level L for (config, spine) index pairs, shape (m, 2**L, 3)."""
        a = self.A[ci, si]
        return a[:, None, :] + self._tau(L)[None, :, None] * (self.B[ci, si] - a)[:, None, :]

    def rho(self, L: int, ci: np.ndarray, si: np.ndarray) -> np.ndarray:
        """Bubble radii of level L for (config, spine) index pairs, shape (m, 2**L)."""
        ci = np.ascontiguousarray(ci, dtype=np.int64)
        si = np.ascontiguousarray(si, dtype=np.int64)
        _radii_kernel(self.A, self.B, self.obstacles.packed, ci, si, L, self._store, self._level)
        return self._store[ci, si, _offset(L) : _offset(L + 1)]

    def connected(
        self,
        i: np.ndarray,
        j: np.ndarray,
        delta: np.ndarray,
        margin: float = 0.0,
        settled: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Are the hulls of configurations i[p] and j[p] connected (condition (2))?

        Args:
            i, j: configuration indices of the P pairs, shape (P,).
            delta: rotation bound of each spine for each pair [m], shape (P, S).
            margin: extra clearance demanded [m] (used with hysteresis for removals).
            settled: spines of pairs another test has certified, shape (P, S) bool (None:
                none); they are reported certified at level ``max_level + 1``.

        Returns:
            (connected (P,), level (P, S)): the level that certified each spine, -1 where none did.
        """
        i = np.ascontiguousarray(i, dtype=np.int64)
        j = np.ascontiguousarray(j, dtype=np.int64)
        P, S = delta.shape
        level = np.empty((P, S), dtype=np.int64)
        ok = np.empty(P, dtype=np.bool_)
        _connected_kernel(
            self.A,
            self.B,
            self.r,
            self.length,
            self.obstacles.packed,
            i,
            j,
            np.ascontiguousarray(delta, dtype=np.float64),
            float(margin),
            int(self.max_level),
            self._store,
            self._level,
            np.zeros((P, S), dtype=np.bool_) if settled is None else np.ascontiguousarray(settled, dtype=np.bool_),
            level,
            ok,
        )
        return ok, level

    def lazy_bubbles(self) -> LazyBubbles:
        """:meth:`bubbles` as these hulls stand now, computed only when first read."""
        return LazyBubbles(self)

    def bubbles(self) -> Bubbles:
        """The bubbles of every configuration at the finest level its checks used."""
        return _bubbles(self.A, self.B, self.obstacles, self.max_level, self._store, self._level)


def _bubbles(
    A: np.ndarray, B: np.ndarray, obstacles: ObstacleSet, max_level: int, store: np.ndarray, level: np.ndarray
) -> Bubbles:
    """The bubbles of spines A, B (n, S, 3) at levels ``level`` (n, S), radii from ``store``
    (computed into it where NaN)."""
    count = int((1 << level[: len(A)]).sum())
    centre, radius = np.empty((count, 3)), np.empty(count)
    config, spine = np.empty(count, np.int64), np.empty(count, np.int64)
    _bubbles_kernel(A, B, obstacles.packed, max_level, store, level, centre, radius, config, spine)
    return Bubbles(centre, radius, config, spine)


class LazyBubbles:
    """The bubbles of hulls as they stood when this was made, computed on first read.

    A strip's update never reads its bubbles (its tests read the radii they need); a display
    does, a few dozen times a second at most. Computing them for every update cost the level-0
    radii of every spine the capsule test had settled (the so101_shelf scene's updates
    1.6 -> 1.9 ms). The hulls' arrays are copied (a few kB), so the strip may go on changing
    its own while another thread reads these; the first read computes them under a lock.
    Read-only arrays, as :class:`Bubbles`'s in a strip state.
    """

    def __init__(self, hulls: ProtectiveHulls):
        A, B, store, level = hulls.A.copy(), hulls.B.copy(), hulls._store[: hulls.n].copy(), hulls.level.copy()
        self._args: tuple | None = (A, B, hulls.obstacles, hulls.max_level, store, level)
        self._value: Bubbles | None = None
        self._lock = threading.Lock()

    def _get(self) -> Bubbles:
        with self._lock:
            if self._value is None:
                assert self._args is not None
                b = _bubbles(*self._args)
                for a in (b.centre, b.radius, b.config, b.spine):
                    a.setflags(write=False)
                self._value, self._args = b, None
            return self._value

    @property
    def centre(self) -> np.ndarray:
        """Bubble centres [m], shape (n_b, 3)."""
        return self._get().centre

    @property
    def radius(self) -> np.ndarray:
        """Bubble radii rho [m], shape (n_b,)."""
        return self._get().radius

    @property
    def config(self) -> np.ndarray:
        """Index of the configuration each bubble belongs to, shape (n_b,)."""
        return self._get().config

    @property
    def spine(self) -> np.ndarray:
        """Index of the spine each bubble is on, shape (n_b,)."""
        return self._get().spine
