"""Alternative routes beside the active strip, and when to switch (issue: the strip never gets stuck).

An elastic strip is a local method: contraction cannot pull it back through an obstacle that
carried it off, and a detour it was pushed into stays as long as repulsion holds it there. The
anchor for the remedy is the homotopy-class planner of the timed elastic band
(teb_local_planner): keep several candidate trajectories, possibly in other topologies, and
switch to the best with a cost hysteresis. Here the candidates are routes from the robot's
configuration to the goal:

- the scene's plan, re-anchored at the robot's configuration;
- paths the planner has found (replans, and searches started when the strip is much longer
  than the straight motion to the goal);
- shortcuts of the active strip itself: a run of configurations dropped wherever the hulls
  certify the shorter motion (the certificate of the current update decides, so a shortcut is
  certified in the current world by construction).

A candidate is certified with the strip's own certificate in the current world before a switch,
and adopted only when its cost is lower by the hysteresis; the scene's plan, the user's, is
returned to unless it costs more by the hysteresis (:func:`back_to_plan`). The cost is the route's joint-space
length (the Euclidean norm over q, metres and radians together, as the execution speed and the
planner measure paths), each segment weighted by the paper's repulsive potential at its ends,
``1 + ROUTE_WEIGHT sum_s ((d0 - d_s) / d0)^2`` over the spines s closer than d0 (§2.5). Why length: it does
not depend on where a route came from, while the contraction's energy is measured against each
route's own unmodified trajectory (zero for any fresh route), so it cannot compare routes of
different origins. Why the weight: a shorter route that passes closer than d0 to an obstacle is
one the repulsion would push away from at once; without the weight the strip would snap back to
it, be pushed off again, and chatter, and with it a detour is left only for a route that is
shorter once its clearance is counted. For the same reason a candidate is never closer to the
obstacles than the strip is (or than d0), and the plan is returned to only once it is clear of
every obstacle's influence: "back on the plan when the plan is free".

The checks cost time, so they run off the hot path: each update earns ``route_share`` of its
own duration as credit, a candidate is checked only when the credit is out of debt, and its check
is paid for afterwards (the cheap tests of whether a kind could pay at all run whenever a gain
is possible).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .certificate import Certificate
from .plan import Route

#: Weight of the clearance term of a route's cost (see the module docstring).
ROUTE_WEIGHT = 1.0


def length(Q: np.ndarray) -> float:
    """Joint-space length of the polyline Q (n, nq) [m and rad together]."""
    return float(np.linalg.norm(np.diff(Q, axis=0), axis=1).sum()) if len(Q) > 1 else 0.0


def off_route(Q: np.ndarray, W: np.ndarray) -> float:
    """The largest joint-space distance [m and rad together] of a configuration of Q (n, nq)
    from the polyline through the waypoints W (K, nq): how far a strip has left its route
    (moving along the route, as the contraction evens the spacing, is not leaving it)."""
    if len(W) < 2:
        return float(np.linalg.norm(Q - W[:1], axis=1).max(initial=0.0))
    a, d = W[:-1], np.diff(W, axis=0)  # (K-1, nq) segment starts and directions
    t = np.einsum("nkj,kj->nk", Q[:, None, :] - a[None], d) / np.maximum(np.einsum("kj,kj->k", d, d), 1e-300)
    nearest = a[None] + np.clip(t, 0.0, 1.0)[..., None] * d[None]  # (n, K-1, nq)
    return float(np.linalg.norm(Q[:, None, :] - nearest, axis=2).min(axis=1).max(initial=0.0))


def route_cost(Q: np.ndarray, clearance: np.ndarray, d0: float) -> float:
    """The cost of a route through configurations Q (n, nq) whose spines' clearances are
    ``clearance`` (n, S) [m] (each spine's smallest): its joint-space length, each segment
    weighted by ``1 + ROUTE_WEIGHT sum_s ((d0 - d_s) / d0)^2`` averaged over its two ends; at
    least its length."""
    if len(Q) < 2:
        return 0.0
    w = ((np.clip(d0 - np.asarray(clearance, dtype=float), 0.0, d0) / d0) ** 2).sum(axis=1)
    seg = np.linalg.norm(np.diff(Q, axis=0), axis=1)
    return float(np.sum(seg * (1.0 + ROUTE_WEIGHT * 0.5 * (w[:-1] + w[1:]))))


@dataclass(frozen=True)
class Candidate:
    """A route from the robot's configuration to the goal, with configurations on it certified
    in the current world.

    Attributes:
        route: the route (its origin says where it came from).
        certificate: the certificate of its configurations, whose parameters are the route's;
            ``certificate.Q[0]`` is the robot's configuration.
        cost: the joint-space length of those configurations.
    """

    route: Route
    certificate: Certificate
    cost: float


def cheaper(candidate_cost: float, active_cost: float, hysteresis: float, gain: float) -> bool:
    """A switch pays: lower by the relative ``hysteresis`` and by at least ``gain`` [m and rad]."""
    return candidate_cost < (1.0 - hysteresis) * active_cost and candidate_cost < active_cost - gain


def back_to_plan(plan_cost: float, active_cost: float, hysteresis: float) -> bool:
    """The scene's plan is returned to unless it costs more than the active route by the
    relative ``hysteresis``: the plan is the user's, so the hysteresis protects it rather than
    the detour. (A detour left by a passing obstacle is barely longer than the plan, often
    by less than any margin, and would otherwise be kept for good; no chatter follows, as the
    plan is taken only once it is clear of every obstacle's influence, where no repulsion acts.)"""
    return plan_cost <= (1.0 + hysteresis) * active_cost


#: Longest jump a shortcut is tested for, in configurations.
LONGEST_JUMP = 16


@functools.lru_cache(maxsize=64)
def shortcut_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i, j) of a strip of n configurations to test for shortcuts: from every i, the jumps
    j = i + 2, 4, 8, 16 (the strip's own consecutive pairs are certified already); the shortest
    chain over them jumps further."""
    i, j = [], []
    for a in range(n - 2):
        step = 2
        while a + step < n and step <= LONGEST_JUMP:
            i.append(a)
            j.append(a + step)
            step *= 2
    return np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64)


def shortest_chain(n: int, i: np.ndarray, j: np.ndarray, ok: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The shortest route through the strip's configurations (indices, increasing) that uses
    consecutive pairs and the certified shortcuts (i[k], j[k]) where ``ok[k]``: a shortest path
    over a DAG in index order, edge weights the joint-space distances."""
    best = np.full(n, np.inf)
    prev = np.full(n, -1, dtype=np.int64)
    best[0] = 0.0
    jumps: dict[int, list[int]] = {}
    for a, b in zip(i[ok].tolist(), j[ok].tolist(), strict=True):
        jumps.setdefault(a, []).append(b)
    for a in range(n - 1):
        for b in [a + 1, *jumps.get(a, [])]:
            d = best[a] + float(np.linalg.norm(Q[b] - Q[a]))
            if d < best[b] - 1e-12:
                best[b], prev[b] = d, a
    path = [n - 1]
    while path[-1] != 0:
        path.append(int(prev[path[-1]]))
    return np.asarray(path[::-1], dtype=np.int64)


#: The most credit that accumulates, and the most debt [s]: after any one check, the next waits
#: at most the time it takes to earn this.
CREDIT_CAP = 0.02


class RouteCredit:
    """The time the candidate checks may take: ``share`` of the strip's own update time.

    A check runs when the credit is not in debt and pays what it took afterwards, so the checks
    take ``share`` of the time over any long run. A check is not made to wait until the credit
    covers what its kind cost last time: that cost is no forecast (the first check of a kind
    loads its compiled kernels, ten times what it costs later; a blocked candidate costs more
    than a clear one), and saving up for it held a strip off a clear plan for 3 s of scene time
    (sweep_stop: the plan's first check took 10 ms, its next 0.5 ms).

    Args:
        share: the fraction of the update time spent on candidates, in [0, 1).
    """

    def __init__(self, share: float):
        self.share = share
        self.credit = 0.0  # [s]

    def earn(self, update_s: float) -> None:
        self.credit = min(self.credit + self.share * update_s, CREDIT_CAP)

    def affordable(self) -> bool:
        return self.credit >= 0.0

    def spend(self, seconds: float) -> None:
        """A check took ``seconds``. One slow check (a kernel compiled on first use, a pause of
        the machine) must not starve the next for long: the debt is bounded by CREDIT_CAP."""
        self.credit = max(self.credit - seconds, -CREDIT_CAP)
