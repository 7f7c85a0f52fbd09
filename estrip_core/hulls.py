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

from dataclasses import dataclass

import numpy as np

from .distance import point_clearance
from .obstacles import ObstacleSet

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


class ProtectiveHulls:
    """Lazily refined protective hulls of n configurations (spine ends A, B of shape (n, S, 3)).

    Bubble radii are computed on demand, level by level, only where a coarser level did not
    certify; every request is one vectorised distance call.
    """

    def __init__(
        self, A: np.ndarray, B: np.ndarray, radius: np.ndarray, obstacles: ObstacleSet, max_level: int = MAX_LEVEL
    ):
        self.A, self.B, self.r = A, B, radius
        self.obstacles = obstacles
        self.max_level = max_level
        self.length = np.linalg.norm(B[0] - A[0], axis=-1)  # (S,), rigid: the same in every configuration
        n, S = A.shape[:2]
        self._rho = [np.full((n, S, 2**L), np.nan) for L in range(max_level + 1)]
        self.level = np.zeros((n, S), dtype=int)  # finest level requested per (config, spine), for display

    def take(self, idx: np.ndarray) -> ProtectiveHulls:
        """The hulls of configurations ``idx`` only, with every bubble already computed."""
        out = ProtectiveHulls(self.A[idx], self.B[idx], self.r, self.obstacles, self.max_level)
        out._rho = [r[idx] for r in self._rho]
        out.level = self.level[idx]
        return out

    @staticmethod
    def _tau(L: int) -> np.ndarray:
        return (np.arange(2**L) + 0.5) / 2**L

    def centres(self, L: int, ci: np.ndarray, si: np.ndarray) -> np.ndarray:
        """Bubble centres of level L for (config, spine) index pairs, shape (m, 2**L, 3)."""
        a = self.A[ci, si]
        return a[:, None, :] + self._tau(L)[None, :, None] * (self.B[ci, si] - a)[:, None, :]

    def rho(self, L: int, ci: np.ndarray, si: np.ndarray) -> np.ndarray:
        """Bubble radii of level L for (config, spine) index pairs, shape (m, 2**L)."""
        store = self._rho[L]
        # Repeated pairs write the same value, so plain fancy assignment is exact (and much
        # faster than np.maximum.at).
        self.level[ci, si] = np.maximum(self.level[ci, si], L)
        missing = np.isnan(store[ci, si, 0])
        if missing.any():
            mc, ms = ci[missing], si[missing]
            key = np.unique(mc * store.shape[1] + ms)  # compute each (config, spine) once
            uc, us = np.divmod(key, store.shape[1])
            pts = self.centres(L, uc, us).reshape(-1, 3)
            if self.obstacles.count:
                store[uc, us] = point_clearance(pts, self.obstacles).reshape(len(uc), 2**L)
            else:
                store[uc, us] = np.inf
        return store[ci, si]

    def connected(
        self, i: np.ndarray, j: np.ndarray, delta: np.ndarray, margin: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Are the hulls of configurations i[p] and j[p] connected (condition (2))?

        Args:
            i, j: configuration indices of the P pairs, shape (P,).
            delta: rotation bound of each spine for each pair [m], shape (P, S).
            margin: extra clearance demanded [m] (used with hysteresis for removals).

        Returns:
            (connected (P,), level (P, S)): the level that certified each spine, -1 where none did.
        """
        P, S = delta.shape
        level = np.full((P, S), -1, dtype=int)
        pending = np.ones((P, S), dtype=bool)
        for L in range(self.max_level + 1):
            pi, ps = np.nonzero(pending)
            if len(pi) == 0:
                break
            ci, cj = i[pi], j[pi]
            m = len(pi)
            rho = self.rho(L, np.concatenate([ci, cj]), np.concatenate([ps, ps]))  # one distance call
            rho_i, rho_j = rho[:m], rho[m:]
            dA = self.A[cj, ps] - self.A[ci, ps]
            dB = self.B[cj, ps] - self.B[ci, ps]
            D = np.linalg.norm(dA[:, None, :] + self._tau(L)[None, :, None] * (dB - dA)[:, None, :], axis=-1)
            h = self.length[ps] / 2 ** (L + 1)
            need = 2.0 * (self.r[ps] + delta[pi, ps] + h + margin)
            ok = np.all(rho_i + rho_j - D > need[:, None], axis=1)
            level[pi[ok], ps[ok]] = L
            pending[pi[ok], ps[ok]] = False
        return ~pending.any(axis=1), level

    def bubbles(self) -> Bubbles:
        """The bubbles of every configuration at the finest level its checks used."""
        n, S = self.level.shape
        cs, rs, cfg, sp = [], [], [], []
        for L in range(self.max_level + 1):
            ci, si = np.nonzero(self.level == L)
            if len(ci) == 0:
                continue
            rho = self.rho(L, ci, si)
            cs.append(self.centres(L, ci, si).reshape(-1, 3))
            rs.append(rho.reshape(-1))
            cfg.append(np.repeat(ci, 2**L))
            sp.append(np.repeat(si, 2**L))
        if not cs:
            return Bubbles(np.zeros((0, 3)), np.zeros(0), np.zeros(0, int), np.zeros(0, int))
        order = np.argsort(np.concatenate(cfg), kind="stable")
        return Bubbles(
            centre=np.concatenate(cs)[order],
            radius=np.concatenate(rs)[order],
            config=np.concatenate(cfg)[order],
            spine=np.concatenate(sp)[order],
        )
