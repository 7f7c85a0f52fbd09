"""The planner the strip falls back on (paper §1): a bidirectional RRT certified by the strip's own
certificate.

When no deformation of the strip can be certified (an obstacle blocks it, a fresh plan runs
through obstacles) this planner searches a detour. Every edge it adds is certified exactly as the
strip is (:class:`~estrip_core.certificate.Certifier`: connected protective hulls with the
rotation bound, self-collision, midpoints inserted where needed), so the path it returns is a
certified strip in the world it planned in, midpoints included: nothing is sampled densely and
nothing is re-checked with another model.

It is *batched*: each iteration draws a batch of samples, extends one tree toward all of them,
and tries to connect every new node to the other tree (RRT-Connect's greedy connection, a few
steps at a time), certifying all the edges of the iteration in one certificate call. It is
*seeded*: the trees may start from chains of configurations already certified (the parts of a
strip on either side of a blocked stretch), and samples are drawn around given seed
configurations (the blocked strip) as well as uniformly around them. It is *incremental*:
:meth:`RRTConnect.advance` works for a time slice and returns, so a strip's updates go on
between slices (the library stays thread-free). Once a path is found it is shortened by
shortcuts, certified the same way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .certificate import Certifier
from .distance import spine_distances
from .obstacles import ObstacleSet
from .params import StripParams
from .robot import BASE_JOINT_NAMES
from .selfcollision import Anchors
from .status import SearchStatus

PLANNING, FOUND, FAILED = SearchStatus.PLANNING, SearchStatus.FOUND, SearchStatus.FAILED

#: Midpoint rounds per planner edge: an edge is certified when its hulls connect once cut into
#: at most 2**EDGE_DEPTH pieces.
EDGE_DEPTH = 4

#: Samples drawn per iteration.
BATCH = 12

#: Steps of a connection attempt from the other tree toward a new node.
CONNECT_STEPS = 6


@dataclass
class _Tree:
    """One tree of the search: nodes (N, nq), each node's parent, the certified configurations
    from its parent to it (midpoints, then the node), and its self-collision anchors."""

    X: np.ndarray
    parent: list[int]
    segment: list[np.ndarray]
    anchors: list[Anchors]

    @staticmethod
    def chain(Q: np.ndarray, anchors: Anchors) -> _Tree:
        """A tree that is the certified chain Q (k, nq) from its root Q[0]."""
        return _Tree(
            Q.copy(),
            [-1, *range(len(Q) - 1)],
            [Q[:1].copy()] + [Q[k : k + 1].copy() for k in range(1, len(Q))],
            [anchors.take(np.array([k])) for k in range(len(Q))],
        )

    def add(self, q: np.ndarray, parent: int, segment: np.ndarray, anchors: Anchors) -> int:
        self.X = np.concatenate([self.X, q[None]])
        self.parent.append(parent)
        self.segment.append(segment)
        self.anchors.append(anchors)
        return len(self.X) - 1

    def branch(self, k: int) -> np.ndarray:
        """The certified configurations from the root to node k, shape (m, nq)."""
        parts = []
        while k >= 0:
            parts.append(self.segment[k])
            k = self.parent[k]
        return np.concatenate(parts[::-1])

    def nearest(self, Q: np.ndarray) -> np.ndarray:
        """Index of the nearest node (joint-space distance) to each of Q (k, nq), shape (k,)."""
        d = np.linalg.norm(self.X[None, :, :] - Q[:, None, :], axis=2)
        return np.argmin(d, axis=1)


class RRTConnect:
    """A bidirectional RRT with greedy connection whose edges the strip's certificate certifies.

    Args:
        certifier: the strip's certifier (its kinematics, hulls and self-collision).
        world: the obstacles to plan around (a snapshot).
        start, goal: configurations, shape (nq,); or the certified chains ``start_chain`` (from
            the start, the root of the first tree) and ``goal_chain`` (to the goal, the root of
            the second), whose configurations join the trees: the parts of a strip before and
            after a blocked stretch. The path found runs from the start to the goal.
        params: the strip's parameters: ``replan_margin`` (clearance every planned motion keeps,
            reduced to half the start's or goal's clearance where they are closer than that),
            ``replan_budget`` (planning time before giving up).
        seeds: configurations to sample around (a blocked strip), shape (m, nq).
        locked: joints that never move (sampled at the start's values), shape (nq,) bool.
        step: largest joint-space length of one tree extension (Euclidean over q).
        base_pad: the base samples x, y within this distance [m] of the roots' and seeds' box.
        joint_pad: other joints sample within this [rad or m] of it.
        shortcuts: shortcut rounds once a path is found.
        seed: of the sampler (runs are reproducible).
    """

    def __init__(
        self,
        certifier: Certifier,
        world: ObstacleSet,
        start: np.ndarray | None,
        goal: np.ndarray | None,
        params: StripParams,
        start_chain: np.ndarray | None = None,
        goal_chain: np.ndarray | None = None,
        seeds: np.ndarray | None = None,
        locked: np.ndarray | None = None,
        step: float = 0.3,
        base_pad: float = 1.5,
        joint_pad: float = 0.6,
        shortcuts: int = 6,
        seed: int = 0,
        anchors: tuple[Anchors, Anchors] | None = None,
    ):
        self.certifier, self.world = certifier, world
        robot = certifier.robot
        chain0 = np.atleast_2d(np.asarray(start_chain if start_chain is not None else start, dtype=float))
        chain1 = np.atleast_2d(np.asarray(goal_chain if goal_chain is not None else goal, dtype=float))
        self.start, self.goal = chain0[0].copy(), chain1[-1].copy()
        sc = certifier.self_collision
        R = sc._rel_joint.shape[1]
        if anchors is None:
            anchors = (Anchors.none(len(chain0), sc.count, R), Anchors.none(len(chain1), sc.count, R))
        a0, a1 = anchors
        # Tree 0 is rooted at the start, tree 1 at the goal; each holds its chain.
        self.trees = [_Tree.chain(chain0, a0), _Tree.chain(chain1[::-1], a1.take(np.arange(len(chain1))[::-1]))]
        self.params = params.replace(insert_rounds=EDGE_DEPTH, max_configs=4096)
        self.budget, self.step, self.shortcuts = float(params.replan_budget), float(step), int(shortcuts)
        self.rng = np.random.default_rng(seed)
        self.locked = np.zeros(robot.nq, dtype=bool) if locked is None else np.asarray(locked, dtype=bool)
        self.seeds = np.zeros((0, robot.nq)) if seeds is None else np.atleast_2d(np.asarray(seeds, dtype=float))
        span = np.concatenate([chain0, chain1, self.seeds])
        pad = np.full(robot.nq, float(joint_pad))
        for name in BASE_JOINT_NAMES[:2]:
            if robot.model.existJointName(name):
                pad[robot.model.joints[robot.model.getJointId(name)].idx_q] = base_pad
        self.lo = np.maximum(span.min(axis=0) - pad, robot.lower)
        self.hi = np.minimum(span.max(axis=0) + pad, robot.upper)
        clear = self._clearance(np.concatenate([chain0, chain1]))
        self.margin = float(min(params.replan_margin, 0.5 * max(float(clear.min()), 0.0)))
        self.status = PLANNING
        self.reason = ""
        self.path: np.ndarray | None = None
        self.elapsed = 0.0  # planning time so far [s]
        self.time_to_path: float | None = None  # planning time until the trees connected [s]
        self.iterations = 0
        self.edges_checked = 0
        self._raw: np.ndarray | None = None
        self._shortcuts_left = self.shortcuts
        self._grow_tree = 0
        self._check_ends()  # a search from or to a configuration in collision fails at once

    # -- public ------------------------------------------------------------------------------
    @property
    def nodes(self) -> int:
        """Nodes of both trees."""
        return len(self.trees[0].X) + len(self.trees[1].X)

    def summary(self) -> dict:
        """Status and timings as a JSON-ready dict (planning time [s], to the first path and in all)."""
        return {
            "status": str(self.status),
            "reason": self.reason,
            "planning_s": round(self.elapsed, 4),
            "time_to_path_s": None if self.time_to_path is None else round(self.time_to_path, 4),
            "nodes": self.nodes,
            "iterations": self.iterations,
            "edges_checked": self.edges_checked,
            "waypoints": None if self.path is None else len(self.path),
        }

    def advance(self, budget: float) -> SearchStatus:
        """Plan for about ``budget`` seconds; returns ``"planning"``, ``"found"`` or ``"failed"``."""
        t0 = time.perf_counter()
        while self.status == PLANNING and time.perf_counter() - t0 < budget:
            if self._raw is None:
                self._iterate(t0)
            elif self._shortcuts_left > 0:
                self._shortcut()
            else:
                self.path, self.status = self._raw, FOUND
        self.elapsed += time.perf_counter() - t0
        if self.status == PLANNING and self.elapsed > self.budget:
            self.status, self.reason = FAILED, f"no path within {self.budget:g} s ({self.nodes} nodes)"
        return self.status

    # -- certificates of many motions at once ------------------------------------------------
    def _clearance(self, Q: np.ndarray) -> np.ndarray:
        if self.world.count == 0:
            return np.full(len(Q), np.inf)
        A, B = self.certifier.spine_ends(self.certifier.kin.compute(Q, jacobians=False))
        return spine_distances(A, B, self.certifier.radius, self.world, self.params.replan_margin).nearest()

    def _certify_chains(self, chains: list[np.ndarray], anchors: list[Anchors]):
        """Certify many chains of motions in one call. ``chains[k]`` (m_k + 1, nq) starts at a
        known configuration whose anchors are ``anchors[k]`` (one row).

        Returns, per chain: how many of its motions, from the start, are certified, and for
        each motion the certified configurations after its start (midpoints, then its end)
        with the anchors of its end.
        """
        Q = np.concatenate(chains)
        lengths = np.array([len(c) for c in chains])
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        edges = np.ones(len(Q) - 1, dtype=bool)
        edges[starts[1:] - 1] = False  # between chains
        u = np.arange(len(Q), dtype=float)  # the given configurations keep whole parameters
        rows = np.repeat(np.arange(len(chains)), lengths)
        row_anchors = Anchors(
            np.concatenate([a.q for a in anchors])[rows], np.concatenate([a.d for a in anchors])[rows]
        )
        cert = self.certifier.certify(
            Q, u, self.world, self.params, anchors=row_anchors, edges=edges, margin=self.margin
        )
        self.edges_checked += int(edges.sum())
        given = np.flatnonzero(cert.u == np.round(cert.u))  # the rows of the given configurations
        out = []
        for s, m in zip(starts, lengths, strict=True):
            pos = given[s : s + m]  # where the chain's configurations are in the certificate
            reached, motions = 0, []
            for a, b in zip(pos[:-1], pos[1:], strict=True):
                if not cert.connected[a:b].all():
                    break
                reached += 1
                motions.append((cert.Q[a + 1 : b + 1], cert.self_distance.anchors.take(np.array([b]))))
            out.append((reached, motions))
        return out

    def _check_ends(self) -> None:
        ends = np.stack([self.start, self.goal])
        cert = self.certifier.certify(ends, np.arange(2.0), self.world, self.params.replace(insert_rounds=0))
        free = self.certifier.free(cert, np.arange(2))
        if not free[0]:
            self.status, self.reason = FAILED, "the start configuration is not free"
        elif not free[1]:
            self.status, self.reason = FAILED, "the goal configuration is not free"

    # -- the search --------------------------------------------------------------------------
    def _samples(self, k: int) -> np.ndarray:
        """k samples: around the seeds (spread growing with the iterations), uniform in the
        box, and the other tree's nodes (a bias toward connecting)."""
        nq = len(self.lo)
        kind = self.rng.random(k)
        S = self.lo + self.rng.random((k, nq)) * (self.hi - self.lo)
        if len(self.seeds):
            near = kind < 0.5
            sigma = min(0.15 * (1.0 + self.iterations / 8.0), 1.0)
            picks = self.seeds[self.rng.integers(0, len(self.seeds), int(near.sum()))]
            S[near] = picks + self.rng.normal(size=picks.shape) * sigma
        other = self.trees[1 - self._grow_tree].X
        bias = kind > 0.9
        S[bias] = other[self.rng.integers(0, len(other), int(bias.sum()))]
        S[:, self.locked] = self.start[self.locked]
        return np.clip(S, self.lo, self.hi)

    def _iterate(self, t0: float) -> None:
        self.iterations += 1
        t = self._grow_tree
        tree, other = self.trees[t], self.trees[1 - t]
        S = self._samples(BATCH)
        near = tree.nearest(S)
        d = S - tree.X[near]
        dist = np.linalg.norm(d, axis=1)
        scale = np.minimum(1.0, self.step / np.maximum(dist, 1e-12))
        Q_new = tree.X[near] + scale[:, None] * d
        keep = dist > 1e-9
        chains = [np.stack([tree.X[n], q]) for n, q in zip(near[keep], Q_new[keep], strict=True)]
        new_nodes = []
        if chains:
            results = self._certify_chains(chains, [tree.anchors[n] for n in near[keep]])
            for n, (reached, motions) in zip(near[keep], results, strict=True):
                if reached:
                    segment, anchors = motions[0]
                    new_nodes.append(tree.add(segment[-1], int(n), segment, anchors))
        self._grow_tree = 1 - t
        if not new_nodes:
            return
        # Greedy connection: the other tree walks toward each new node, CONNECT_STEPS at most.
        targets = tree.X[new_nodes]
        near_o = other.nearest(targets)
        chains, counts = [], []
        for x, n in zip(targets, near_o, strict=True):
            y = other.X[n]
            m = max(1, int(np.ceil(np.linalg.norm(x - y) / self.step)))
            s = np.linspace(0.0, 1.0, m + 1)[: CONNECT_STEPS + 1]
            chains.append(y + s[:, None] * (x - y))
            counts.append(m)
        results = self._certify_chains(chains, [other.anchors[n] for n in near_o])
        for node, n, m, (_, motions) in zip(new_nodes, near_o, counts, results, strict=True):
            parent = int(n)
            for k, (segment, anchors) in enumerate(motions):
                if k == m - 1:  # the last motion reaches the new node itself: connected
                    self._connect(t, node, 1 - t, parent, segment)
                    self.time_to_path = self.elapsed + time.perf_counter() - t0
                    return
                parent = other.add(segment[-1], parent, segment, anchors)

    def _connect(self, t: int, node: int, o: int, parent: int, last: np.ndarray) -> None:
        """The path through node ``node`` of tree t and node ``parent`` of tree o, which the
        certified configurations ``last`` (ending at node's configuration) join."""
        a = self.trees[t].branch(node)  # root_t .. node
        b = np.concatenate([self.trees[o].branch(parent), last[:-1]])  # root_o .. (just before node)
        path = np.concatenate([a, b[::-1]]) if t == 0 else np.concatenate([b, a[::-1]])
        self._raw = path

    # -- smoothing ---------------------------------------------------------------------------
    def _shortcut(self) -> None:
        """One round of shortcuts: direct motions between random pairs of path configurations,
        certified in one call; the non-overlapping ones that shorten the path most are taken."""
        self._shortcuts_left -= 1
        P = self._raw
        n = len(P)
        if n <= 2:
            self._shortcuts_left = 0
            return
        pairs = set()
        for _ in range(3 * BATCH):
            i, j = sorted(self.rng.choice(n, size=2, replace=False))
            if j - i >= 2:
                pairs.add((int(i), int(j)))
        if not pairs:
            return
        pairs_list = sorted(pairs)
        chains = []
        for i, j in pairs_list:
            m = max(1, int(np.ceil(np.linalg.norm(P[j] - P[i]) / self.step)))
            chains.append(P[i] + np.linspace(0.0, 1.0, m + 1)[:, None] * (P[j] - P[i]))
        sc = self.certifier.self_collision
        none = Anchors.none(1, sc.count, sc._rel_joint.shape[1])
        results = self._certify_chains(chains, [none] * len(chains))
        seg_len = np.linalg.norm(np.diff(P, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        found = []
        for (i, j), chain, (reached, motions) in zip(pairs_list, chains, results, strict=True):
            if reached == len(chain) - 1:
                gain = (cum[j] - cum[i]) - np.linalg.norm(P[j] - P[i])
                if gain > 1e-6:
                    found.append((gain, i, j, np.concatenate([m[0] for m in motions])))
        found.sort(key=lambda f: -f[0])
        taken: list[tuple[int, int, np.ndarray]] = []
        for _, i, j, via in found:
            if all(j <= a or i >= b for a, b, _ in taken):
                taken.append((i, j, via))
        if not taken:
            return
        taken.sort()
        parts, at = [], 0
        for i, j, via in taken:
            parts.append(P[at : i + 1])
            parts.append(via[:-1])
            at = j
        parts.append(P[at:])
        self._raw = np.concatenate(parts)
