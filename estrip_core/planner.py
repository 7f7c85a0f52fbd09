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
BATCH = 24

#: Most configurations one certificate call of the search may reach, inserted midpoints included
#: (its motions are certified in groups small enough: a motion of depth d becomes at most 2**d
#: pieces). A call's working set is ~19 kB per configuration (mobile_ur5: kinematics with
#: Jacobians, hulls, self-collision bounds, and their copy in the strip's order), and the app's
#: resident memory keeps the high-water mark of its largest call (glibc reuses the pages, it
#: does not return them): unbounded, a shortcut round of 49 motions reached 1071 configurations
#: (+19.9 MB), and each record call raised a soak's RSS by 6-14 MB long after its warm-up.
#: The answers are the same in groups (each motion's certificate depends on its own
#: configurations and anchors alone).
CERTIFY_CONFIGS = 512

#: Steps of a connection attempt from the other tree toward a new node.
CONNECT_STEPS = 6

#: Iterations without a path after which the search halves its margin.
MARGIN_PATIENCE = 25

#: A lazy search's configurations checked along each new motion (the last is its end): the
#: check of configurations alone is cheap, and a motion whose checked points are free is much
#: more likely to pass its certificate later.
LAZY_CHECKS = 2

#: The search is lazy by default (see :attr:`RRTConnect.lazy`).
LAZY = True

#: A lazy search's step from a node halves (down to ``STEP_FLOOR`` of ``step``) each iteration
#: a motion from it fails, and a node's first step is twice its parent's (up to the full step):
#: a motion out of a tight spot certifies only in short pieces (from a hand 0.6 mm from a
#: ball, none of 20 random motions of 0.1 rad certified within the midpoint rounds, 13 of 20
#: of 0.02 rad), and with full steps from there the search never left its root.
STEP_FLOOR = 0.04

#: The same floor for a tree's root (the robot's configuration, the goal): it is given, so it
#: may be arbitrarily close to an obstacle, and every path leaves through it. From a goal whose
#: hand's hull was 0.05 mm from a sphere (a reaction-bench layout) no motion of STEP_FLOOR
#: certified: the search ran its whole budget with thousands of nodes, all dead but seven.
ROOT_STEP_FLOOR = 0.001

#: Largest joint-space length of one tree extension (Euclidean over q, rad or m). With the lazy
#: search and the halving above, a long step costs two configuration checks and shrinks where
#: it fails, so fewer nodes span the clutter: over 32 reaction-bench layouts (two seeds) the
#: recovery's median went 62 / 50 ms -> 41 / 51 ms with 0.8 (1.0: 41 / 43 ms) and the strips
#: after it were smaller (56 / 41 -> 50 / 32 configurations); a mobile base's first search in
#: ``blocked_corridor`` took 13-22 ms with 0.8 as with 0.5, but once 0.1 s with 1.0.
STEP = 0.8


@dataclass
class _ShortcutRound:
    """A round of shortcuts under way: its pairs (i, j) of path configurations, increasing; the
    motions P[i] -> P[j], shape (2, nq) each; and the certificate answers of the first
    ``len(results)`` of them (as :meth:`RRTConnect._certify_chains` gives them)."""

    pairs: list[tuple[int, int]]
    chains: list[np.ndarray]
    results: list[tuple[int, list[tuple[np.ndarray, int]]]]


class _Tree:
    """One tree of the search: nodes, each node's parent, the configurations from its parent to
    it (midpoints, then the node), and its self-collision anchors (arrays that grow).

    An edge is *certified* when its configurations passed the certificate; a lazy search
    (:attr:`RRTConnect.lazy`) adds edges whose node alone was checked, and certifies them only
    on a path between the trees. A node whose edge failed is *dead*, with its subtree.
    """

    def __init__(self, Q: np.ndarray, anchors: Anchors):
        """A tree that is the certified chain Q (k, nq) from its root Q[0]."""
        k = len(Q)
        cap = max(64, 2 * k)
        self.X = np.empty((cap, Q.shape[1]))
        self.X[:k] = Q
        self.aq = np.empty((cap, *anchors.q.shape[1:]))
        self.ad = np.empty((cap, anchors.d.shape[1]))
        self.aq[:k], self.ad[:k] = anchors.q, anchors.d
        self.alive = np.ones(cap, dtype=bool)
        self.scale = np.ones(cap)  # each node's step, a fraction of the search's (lazy search)
        self.n = k
        self.parent = [-1, *range(k - 1)]
        self.segment = [Q[j : j + 1].copy() for j in range(k)]
        self.certified = [True] * k

    @property
    def nodes(self) -> np.ndarray:
        return self.X[: self.n]

    def anchors(self, idx: np.ndarray) -> Anchors:
        return Anchors(self.aq[idx], self.ad[idx])

    def add(
        self, q: np.ndarray, parent: int, segment: np.ndarray, aq: np.ndarray, ad: np.ndarray, certified: bool = True
    ) -> int:
        if self.n == len(self.X):
            self.X = np.concatenate([self.X, np.empty_like(self.X)])
            self.aq = np.concatenate([self.aq, np.empty_like(self.aq)])
            self.ad = np.concatenate([self.ad, np.empty_like(self.ad)])
            self.alive = np.concatenate([self.alive, np.ones_like(self.alive)])
            self.scale = np.concatenate([self.scale, np.ones_like(self.scale)])
        self.X[self.n], self.aq[self.n], self.ad[self.n] = q, aq, ad
        self.scale[self.n] = min(1.0, 2.0 * self.scale[parent])
        self.parent.append(parent)
        self.segment.append(segment)
        self.certified.append(certified)
        self.n += 1
        return self.n - 1

    def lineage(self, k: int) -> list[int]:
        """The nodes from the root to node k."""
        out = []
        while k >= 0:
            out.append(k)
            k = self.parent[k]
        return out[::-1]

    def branch(self, k: int) -> np.ndarray:
        """The certified configurations from the root to node k, shape (m, nq)."""
        line = self.lineage(k)
        assert all(self.certified[j] for j in line)  # a path is made of certified motions only
        return np.concatenate([self.segment[j] for j in line])

    def shorten(self, nodes) -> None:
        """A motion from each of ``nodes`` failed: their next steps are half as long (down to
        ``STEP_FLOOR``, ``ROOT_STEP_FLOOR`` for the root)."""
        idx = np.unique(np.asarray(nodes, dtype=np.int64))
        floor = np.where(idx == 0, ROOT_STEP_FLOOR, STEP_FLOOR)
        self.scale[idx] = np.maximum(0.5 * self.scale[idx], floor)

    def kill(self, k: int) -> None:
        """Node k's edge failed its certificate: it and its subtree leave the search (a child
        always comes after its parent, so one pass in order finds the subtree)."""
        self.alive[k] = False
        for j in range(k + 1, self.n):
            if not self.alive[self.parent[j]]:
                self.alive[j] = False

    def nearest(self, Q: np.ndarray) -> np.ndarray:
        """Index of the nearest live node (joint-space distance) to each of Q (k, nq), shape (k,)."""
        X = self.nodes
        d = (np.einsum("nk,nk->n", X, X)[None, :] - 2.0 * Q @ X.T) + np.einsum("mk,mk->m", Q, Q)[:, None]
        d[:, ~self.alive[: self.n]] = np.inf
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
        batch: samples per iteration (a background search takes fewer, for short slices).
        handover: offer the first path found (:attr:`first_path`) before shortening it, and
            return from :meth:`advance` as soon as it is found.
        lazy: grow the trees with motions whose configurations alone are checked (the end and
            ``LAZY_CHECKS - 1`` points before it), and certify the motions only on a path that
            joins the trees, all of that path's at once; a motion that fails is dropped with
            its subtree and the search goes on. In clutter most motions toward a sample are
            blocked, and certifying each (midpoint rounds) was most of the planning time. The
            path is certified exactly as without it. None: ``LAZY``.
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
        step: float = STEP,
        base_pad: float = 1.5,
        joint_pad: float = 0.6,
        shortcuts: int = 3,
        seed: int = 0,
        anchors: tuple[Anchors, Anchors] | None = None,
        batch: int = BATCH,
        handover: bool = False,
        lazy: bool | None = None,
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
        self.trees = [_Tree(chain0, a0), _Tree(chain1[::-1], a1.take(np.arange(len(chain1))[::-1]))]
        self.params = params.replace(insert_rounds=EDGE_DEPTH, max_configs=4096)
        self.budget, self.step, self.shortcuts = float(params.replan_budget), float(step), int(shortcuts)
        self.batch = int(batch)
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
        self.motions_dropped = 0  # lazy: motions that failed their certificate on a path (with their subtrees)
        self._raw: np.ndarray | None = None
        self.handover = bool(handover)
        self._first: np.ndarray | None = None
        self._shortcuts_left = self.shortcuts
        self._round: _ShortcutRound | None = None  # the shortcut round under way, if any
        self._pair_s = 0.0  # the last chunk's certificate time per shortcut pair [s] (0: none yet)
        self._grow_tree = 0
        self.lazy = LAZY if lazy is None else bool(lazy)
        self._check_ends()  # a search from or to a configuration in collision fails at once

    # -- public ------------------------------------------------------------------------------
    @property
    def nodes(self) -> int:
        """Nodes of both trees."""
        return self.trees[0].n + self.trees[1].n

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
            "lazy": self.lazy,
            "motions_dropped": self.motions_dropped,
            "waypoints": None if self.path is None else len(self.path),
        }

    @property
    def first_path(self) -> np.ndarray | None:
        """The first path found, before any shortcut, when the search hands it over
        (``handover``); certified like :attr:`path`, shape (K, nq)."""
        return self._first if self.handover else None

    def advance(self, budget: float) -> SearchStatus:
        """Plan for about ``budget`` seconds; returns ``"planning"``, ``"found"`` or ``"failed"``.
        With ``handover``, it returns as soon as the first path is found (still ``"planning"``
        while shortcuts are due): that path is wanted now, the shortcuts can wait a slice."""
        t0 = time.perf_counter()
        while self.status == PLANNING and time.perf_counter() - t0 < budget:
            if self._raw is None:
                if self.lazy:
                    self._iterate_lazy(t0)
                else:
                    self._iterate(t0)
                if self._raw is not None and self.handover and self._shortcuts_left > 0:
                    break
            elif self._shortcuts_left > 0 or self._round is not None:
                self._shortcut(budget - (time.perf_counter() - t0))
            else:
                self.path, self.status = self._raw, FOUND
        self.elapsed += time.perf_counter() - t0
        if self.status == PLANNING and self.elapsed > self.budget:
            self.status, self.reason = FAILED, f"no path within {self.budget:g} s ({self.nodes} nodes)"
        return self.status

    # -- certificates of many motions at once ------------------------------------------------
    def _clearance(self, Q: np.ndarray) -> np.ndarray:
        return self.certifier.clearance(Q, self.world, self.params.replan_margin)

    def _certify_chains(self, chains: list[np.ndarray], anchors: Anchors, depth: int = EDGE_DEPTH):
        """Certify many chains of motions, in as few calls as :data:`CERTIFY_CONFIGS` allows.
        ``chains[k]`` (m_k + 1, nq) starts at a known configuration whose anchors are row k of
        ``anchors``.

        Returns, per chain: how many of its motions, from the start, are certified, and for
        each certified motion the configurations after its start (midpoints, then its end);
        and the certificates' anchors with, per chain, the row of each motion's end.
        """
        pieces = 2**depth  # the most configurations a motion becomes, its end included
        groups: list[list[int]] = [[]]
        size = 0
        for k, chain in enumerate(chains):
            cost = 1 + (len(chain) - 1) * pieces
            if groups[-1] and size + cost > CERTIFY_CONFIGS:
                groups.append([])
                size = 0
            groups[-1].append(k)
            size += cost
        if len(groups) == 1:  # the usual batch: one call, its answers as they are
            return self._certify_group(chains, anchors, depth)
        out: list[tuple[int, list[tuple[np.ndarray, int]]]] = [(0, [])] * len(chains)
        aq, ad = [], []
        offset = 0  # rows of the anchors of the groups before
        for group in groups:
            results, got = self._certify_group([chains[k] for k in group], anchors.take(np.array(group)), depth)
            for k, (reached, motions) in zip(group, results, strict=True):
                out[k] = (reached, [(Q, row + offset) for Q, row in motions])
            aq.append(got.q)
            ad.append(got.d)
            offset += len(got.d)
        return out, Anchors(np.concatenate(aq), np.concatenate(ad))

    def _certify_group(self, chains: list[np.ndarray], anchors: Anchors, depth: int):
        """:meth:`_certify_chains` in one certificate call (``anchors``: one row per chain)."""
        Q = np.concatenate(chains)
        lengths = np.array([len(c) for c in chains])
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        edges = np.ones(len(Q) - 1, dtype=bool)
        edges[starts[1:] - 1] = False  # between chains
        u = np.arange(len(Q), dtype=float)  # the given configurations keep whole parameters
        rows = np.repeat(np.arange(len(chains)), lengths)
        params = self.params if depth == EDGE_DEPTH else self.params.replace(insert_rounds=depth)
        cert = self.certifier.certify(
            Q, u, self.world, params, anchors=anchors.take(rows), edges=edges, margin=self.margin, capsules=False
        )
        self.edges_checked += int(edges.sum())
        given = np.flatnonzero(cert.u == np.round(cert.u))  # the rows of the given configurations
        bad = np.concatenate([[0], np.cumsum(~cert.connected)])  # disconnected pairs before each row
        out = []
        for s, m in zip(starts, lengths, strict=True):
            pos = given[s : s + m]  # where the chain's configurations are in the certificate
            ok = bad[pos[1:]] == bad[pos[:-1]]  # every pair of the motion connected
            reached = int(np.argmin(ok)) if not ok.all() else len(ok)
            out.append(
                (
                    reached,
                    [(cert.Q[a + 1 : b + 1], int(b)) for a, b in zip(pos[:reached], pos[1 : reached + 1], strict=True)],
                )
            )
        return out, cert.self_distance.anchors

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
        other = self.trees[1 - self._grow_tree].nodes
        bias = kind > 0.9
        S[bias] = other[self.rng.integers(0, len(other), int(bias.sum()))]
        S[:, self.locked] = self.start[self.locked]
        return np.clip(S, self.lo, self.hi)

    def _extensions(self) -> tuple[int, np.ndarray, np.ndarray]:
        """Start an iteration: the tree t it grows, and its nodes ``near`` (k,) nearest to a
        batch of samples with the configurations ``Q_new`` (k, nq) one node's step toward them."""
        self.iterations += 1
        if self.iterations % MARGIN_PATIENCE == 0 and self.margin > 1e-4:
            self.margin *= 0.5  # a long search: the passage may be narrower than the margin
        t = self._grow_tree
        tree = self.trees[t]
        S = self._samples(self.batch)
        near = tree.nearest(S)
        d = S - tree.X[near]
        dist = np.linalg.norm(d, axis=1)
        keep = dist > 1e-9
        near, d, dist = near[keep], d[keep], dist[keep]
        Q_new = tree.X[near] + np.minimum(1.0, self.step * tree.scale[near] / dist)[:, None] * d
        return t, near, Q_new

    def _walks(self, other: _Tree, targets: np.ndarray) -> tuple[np.ndarray, list[tuple[np.ndarray, int]]]:
        """The greedy connection's walks of tree ``other`` toward each of ``targets`` (k, nq):
        the nodes they start from (k,), and each walk's configurations (at most CONNECT_STEPS
        motions of one node's step) with the number of motions that would reach its target."""
        near_o = other.nearest(targets)
        walks = []
        for x, n in zip(targets, near_o, strict=True):
            y = other.X[n]
            m = max(1, int(np.ceil(np.linalg.norm(x - y) / (self.step * other.scale[n]))))
            walks.append((y + np.linspace(0.0, 1.0, m + 1)[: CONNECT_STEPS + 1, None] * (x - y), m))
        return near_o, walks

    def _iterate(self, t0: float) -> None:
        t, near, Q_new = self._extensions()
        tree, other = self.trees[t], self.trees[1 - t]
        new_nodes = []
        if len(near):
            chains = [np.stack([tree.X[n], q]) for n, q in zip(near, Q_new, strict=True)]
            results, anchors = self._certify_chains(chains, tree.anchors(near))
            for n, (reached, motions) in zip(near, results, strict=True):
                if reached:
                    segment, row = motions[0]
                    new_nodes.append(tree.add(segment[-1], int(n), segment, anchors.q[row], anchors.d[row]))
        self._grow_tree = 1 - t
        if not new_nodes:
            return
        # Greedy connection: the other tree walks toward each new node, CONNECT_STEPS at most.
        near_o, chain_counts = self._walks(other, tree.X[new_nodes])
        chains, counts = [c for c, _ in chain_counts], [m for _, m in chain_counts]
        walks = self._walk(chains, other.anchors(near_o))
        for node, n, m, motions in zip(new_nodes, near_o, counts, walks, strict=True):
            parent = int(n)
            for k, (segment, aq, ad) in enumerate(motions):
                if k == m - 1:  # the last motion reaches the new node itself: connected
                    self._connect(t, node, 1 - t, parent, segment)
                    self.time_to_path = self.elapsed + time.perf_counter() - t0
                    return
                parent = other.add(segment[-1], parent, segment, aq, ad)

    def _walk(
        self, chains: list[np.ndarray], anchors: Anchors
    ) -> list[list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
        """The certified motions of each chain from its start, as (configurations, anchor q,
        anchor d) of each motion's end: the first motion of every chain is certified first, the
        rest only of the chains whose first motion is (a connection that is blocked at once, the
        usual case in clutter, then costs one motion, not CONNECT_STEPS)."""
        head, a1 = self._certify_chains([c[:2] for c in chains], anchors)
        out = [[(mo[0][0], a1.q[mo[0][1]], a1.d[mo[0][1]])] if reached else [] for reached, mo in head]
        more = [k for k, (reached, _) in enumerate(head) if reached and len(chains[k]) > 2]
        if more:
            rows = np.array([head[k][1][0][1] for k in more])
            tail, a2 = self._certify_chains([chains[k][1:] for k in more], a1.take(rows))
            for k, (_, motions) in zip(more, tail, strict=True):
                out[k].extend((seg, a2.q[row], a2.d[row]) for seg, row in motions)
        return out

    def _connect(self, t: int, node: int, o: int, parent: int, last: np.ndarray) -> None:
        """The path through node ``node`` of tree t and node ``parent`` of tree o, which the
        certified configurations ``last`` (ending at node's configuration) join."""
        a = self.trees[t].branch(node)  # root_t .. node
        b = np.concatenate([self.trees[o].branch(parent), last[:-1]])  # root_o .. (just before node)
        path = np.concatenate([a, b[::-1]]) if t == 0 else np.concatenate([b, a[::-1]])
        self._raw = self._first = path

    # -- the lazy search ---------------------------------------------------------------------
    def _motions_free(self, P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, Anchors]:
        """Are the ``LAZY_CHECKS`` configurations along each motion P[k] -> Q[k] (the last is
        Q[k]) free? shape (k,); and the anchors of each Q[k]. The lazy search's test of a motion."""
        s = np.arange(1, LAZY_CHECKS + 1) / LAZY_CHECKS
        X = (P[:, None, :] + s[None, :, None] * (Q - P)[:, None, :]).reshape(-1, P.shape[1])
        free, anchors = self.certifier.configurations_free(X, self.world, self.margin)
        ends = np.arange(len(P)) * LAZY_CHECKS + LAZY_CHECKS - 1
        return np.asarray(free.reshape(len(P), LAZY_CHECKS).all(axis=1)), anchors.take(ends)

    def _walks_free(self, walks: list[np.ndarray]) -> list[tuple[np.ndarray, Anchors]]:
        """For each walk (m + 1, nq): whether each of its motions is free (:meth:`_motions_free`),
        shape (m,), and the anchors of each motion's end. The first motion of every walk is
        checked first, the rest only of the walks whose first motion is free (most walks in
        clutter are blocked at once); a motion after a blocked one is reported blocked."""
        head, head_anchors = self._motions_free(np.stack([w[0] for w in walks]), np.stack([w[1] for w in walks]))
        more = [k for k, w in enumerate(walks) if head[k] and len(w) > 2]
        out = []
        for k, w in enumerate(walks):
            ok = np.zeros(len(w) - 1, dtype=bool)
            ok[0] = head[k]
            a = head_anchors.take(np.full(len(w) - 1, k))
            out.append((ok, a))
        if more:
            starts = np.concatenate([walks[k][1:-1] for k in more])
            ends = np.concatenate([walks[k][2:] for k in more])
            tail, tail_anchors = self._motions_free(starts, ends)
            at = 0
            for k in more:
                m = len(walks[k]) - 2
                ok, a = out[k]
                ok[1:] = tail[at : at + m]
                a.q[1:], a.d[1:] = tail_anchors.q[at : at + m], tail_anchors.d[at : at + m]
                at += m
        return out

    def _iterate_lazy(self, t0: float) -> None:
        """One iteration of the lazy search: extend one tree toward a batch of samples and walk
        the other toward every new node (motions checked by their configurations only), then
        certify the motions of every path that joined the trees, in one call."""
        t, near, Q_new = self._extensions()
        tree, other = self.trees[t], self.trees[1 - t]
        self._grow_tree = 1 - t
        if not len(near):
            return
        ok, anchors = self._motions_free(tree.X[near], Q_new)
        tree.shorten(near[~ok])
        new_nodes = [
            tree.add(Q_new[k], int(near[k]), Q_new[k : k + 1].copy(), anchors.q[k], anchors.d[k], certified=False)
            for k in np.flatnonzero(ok)
        ]
        if not new_nodes:
            return
        # The other tree walks toward each new node, CONNECT_STEPS motions at most, each checked
        # by its configurations; a walk that reaches the node is a path to certify.
        near_o, walks = self._walks(other, tree.X[new_nodes])
        free = self._walks_free([w for w, _ in walks])
        joins = []  # (new node, the other tree's node it joins from)
        for node, n, (walk, m), (ok, anchors) in zip(new_nodes, near_o, walks, free, strict=True):
            parent = int(n)
            for k in range(len(ok)):
                if not ok[k]:
                    break
                if k == m - 1:  # this motion reaches the new node
                    joins.append((node, parent))
                    break
                q = walk[k + 1]
                parent = other.add(q, parent, q[None].copy(), anchors.q[k], anchors.d[k], certified=False)
        if joins:
            self._certify_joins(t, joins, t0)

    def _certify_joins(self, t: int, joins: list[tuple[int, int]], t0: float) -> None:
        """Certify, in one call, every uncertified motion of the paths through the joins
        (node of tree t, node of the other tree it was reached from) and the joining motions;
        a tree motion that fails leaves the search with its subtree. The first join whose
        motions are all certified is the path."""
        o = 1 - t
        trees = self.trees
        todo: dict[tuple[int, int], int] = {}  # (tree, node) -> chain index of its motion
        for node, parent in joins:
            for tree_id, k in ((t, node), (o, parent)):
                for j in trees[tree_id].lineage(k):
                    if not trees[tree_id].certified[j] and (tree_id, j) not in todo:
                        todo[(tree_id, j)] = len(todo)
        chains, aq, ad = [], [], []
        for tree_id, j in todo:
            tr = trees[tree_id]
            chains.append(np.stack([tr.X[tr.parent[j]], tr.X[j]]))
            aq.append(tr.aq[tr.parent[j]])
            ad.append(tr.ad[tr.parent[j]])
        for node, parent in joins:  # the joining motion: from the other tree's node to the new node
            chains.append(np.stack([trees[o].X[parent], trees[t].X[node]]))
            aq.append(trees[o].aq[parent])
            ad.append(trees[o].ad[parent])
        results, anchors = self._certify_chains(chains, Anchors(np.stack(aq), np.stack(ad)))
        for (tree_id, j), (reached, motions) in zip(todo, results[: len(todo)], strict=True):
            tr = trees[tree_id]
            if reached:
                segment, row = motions[0]
                tr.segment[j], tr.certified[j] = segment, True
                tr.aq[j], tr.ad[j] = anchors.q[row], anchors.d[row]
            elif tr.alive[j]:
                tr.kill(j)
                self.motions_dropped += 1
                tr.shorten(tr.parent[j])
        for (node, parent), (reached, motions) in zip(joins, results[len(todo) :], strict=True):
            line_t, line_o = trees[t].lineage(node), trees[o].lineage(parent)
            if reached and all(trees[t].certified[j] for j in line_t) and all(trees[o].certified[j] for j in line_o):
                self._connect(t, node, o, parent, motions[0][0])
                self.time_to_path = self.elapsed + time.perf_counter() - t0
                return

    # -- smoothing ---------------------------------------------------------------------------
    def _shortcut(self, budget: float) -> None:
        """Work on a round of shortcuts for about ``budget`` seconds: direct motions between
        random pairs of path configurations (the whole path first), certified with midpoints
        inserted where needed; once every pair of the round is, the non-overlapping ones that
        shorten the path most are taken.

        A round is certified a chunk of pairs at a time, as many as the budget affords at the
        last chunk's cost per pair (one at first): one pair's motion cut into up to
        2**(EDGE_DEPTH + 1) pieces is the least step, where a whole round of 49 pairs in one call
        had taken 13.6 ms (median; 43 ms at most) of a 4 ms slice, on the reaction bench,
        while the strip it shortens was live. The answers are those of one call (each motion's
        certificate depends on its own configurations alone)."""
        if self._round is None:
            self._shortcuts_left -= 1
            self._round = self._shortcut_round()
            if self._round is None:
                return
        rnd = self._round
        rest = len(rnd.pairs) - len(rnd.results)
        k = 1 if self._pair_s <= 0.0 else int(np.clip(budget / self._pair_s, 1, rest))
        chains = rnd.chains[len(rnd.results) : len(rnd.results) + k]
        sc = self.certifier.self_collision
        none = Anchors.none(len(chains), sc.count, sc._rel_joint.shape[1])
        t0 = time.perf_counter()
        results, _ = self._certify_chains(chains, none, depth=EDGE_DEPTH + 1)
        self._pair_s = (time.perf_counter() - t0) / len(chains)
        rnd.results.extend(results)
        if len(rnd.results) < len(rnd.pairs):
            return
        self._round = None
        self._take_shortcuts(rnd)

    def _shortcut_round(self) -> _ShortcutRound | None:
        """The pairs of the next round (the whole path in the first), or None when there are none."""
        P = self._raw
        assert P is not None  # shortcuts follow a found path
        n = len(P)
        if n <= 2:
            self._shortcuts_left = 0
            return None
        pairs = {(0, n - 1)} if self._shortcuts_left == self.shortcuts - 1 else set()
        for _ in range(2 * self.batch):
            i, j = sorted(self.rng.choice(n, size=2, replace=False))
            if j - i >= 2:
                pairs.add((int(i), int(j)))
        if not pairs:
            return None
        pairs_list = sorted(pairs)
        return _ShortcutRound(pairs_list, [np.stack([P[i], P[j]]) for i, j in pairs_list], [])

    def _take_shortcuts(self, rnd: _ShortcutRound) -> None:
        """Replace the path's stretches by the round's certified shortcuts that shorten it most
        (non-overlapping, the largest gain first)."""
        P = self._raw
        assert P is not None
        seg_len = np.linalg.norm(np.diff(P, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        found = []
        for (i, j), (reached, motions) in zip(rnd.pairs, rnd.results, strict=True):
            if reached:
                gain = (cum[j] - cum[i]) - np.linalg.norm(P[j] - P[i])
                if gain > 1e-6:
                    found.append((gain, i, j, motions[0][0]))
        found.sort(key=lambda f: -f[0])
        taken: list[tuple[int, int, np.ndarray]] = []
        for _, i, j, via in found:
            if all(j <= a or i >= b for a, b, _ in taken):
                taken.append((i, j, via))
        if not taken:
            return
        taken.sort(key=lambda f: f[0])
        parts, at = [], 0
        for i, j, via in taken:
            parts.append(P[at : i + 1])
            parts.append(via[:-1])
            at = j
        parts.append(P[at:])
        self._raw = np.concatenate(parts)
