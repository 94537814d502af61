"""The roadmaps of P problems that share samples and kNN candidates (P = 1 for ``PRM``).

Milestones are the samples valid in at least one problem; each problem keeps its own valid
milestones and edges, and the problems' roadmaps form one block-diagonal CSR graph. A roadmap
grows in rounds (:meth:`Roadmaps.grow`): draw samples (uniform, plus focus and tree samples
around unsolved starts and goals), keep the valid ones, relink every milestone to its k nearest
neighbours, and (non-lazy) check the new edges. Edges carry a check state (:data:`UNKNOWN`,
:data:`VALID`, :data:`INVALID`) that later queries reuse. Internal to the PRM planners.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import torch

from torchplan.errors import BudgetExceeded
from torchplan.knn import KNNResult, LSHConfig, LSHIndex, knn_brute
from torchplan.planners.certify import MotionCertifier
from torchplan.planners.graph import Graph, graph_from_edges
from torchplan.planners.local import check_motions
from torchplan.planners.prm_config import PhaseTimer, PRMConfig
from torchplan.planners.sampling import hash_uniform
from torchplan.planners.space import ConfigSpace
from torchplan.planners.validity import Validity

__all__ = [
    "CLAIMED",
    "INVALID",
    "PROVEN",
    "SCREENED",
    "SMALL_ROADMAP",
    "UNKNOWN",
    "VALID",
    "Neighbours",
    "Roadmaps",
    "TreeNodes",
]

# check states of an edge (Roadmaps.state) and of a start / goal link
UNKNOWN, VALID, INVALID = 0, 1, 2
# bits of Roadmaps.proven: a valid edge is certified; an unknown edge passed the coarse screen;
# the edge's state (valid, certified) was read from a file and is confirmed before use
PROVEN, SCREENED, CLAIMED = 1, 2, 4


class TreeNodes(NamedTuple):
    """Configurations likely connected to each unsolved start and goal (tree samples grow
    from them): ``nodes`` (N, dof) and ``tree`` (N,) int64, the focus row each belongs to."""

    nodes: torch.Tensor
    tree: torch.Tensor


SMALL_ROADMAP = 6000
"""Up to this many points, ``knn="auto"`` finds neighbours exactly (cheaper than an index)."""
_ROWS = 1024  # query rows per block of the small exact search


class Neighbours:
    """kNN over the milestones' embedding: an LSH index or an exact search.

    ``method``: "lsh", "exact" (``knn_brute``) or "auto" (an exact blocked search up to
    :data:`SMALL_ROADMAP` points, LSH beyond); ``self.method`` is then the one used.
    ``lsh_config``: the index's settings, None for one table, tiles of 32 queries and windows
    of 64 points (a roadmap needs near neighbours, not exactly the nearest).
    """

    def __init__(self, points: torch.Tensor, method: str, lsh_config: LSHConfig | None):
        self.points = points
        self.small = method == "auto" and points.shape[0] <= SMALL_ROADMAP
        self.method = "exact" if method == "exact" or self.small else "lsh"
        self.index = None
        if self.method == "lsh" and points.shape[0] > 0:
            config = lsh_config
            if config is None:
                config = LSHConfig(num_tables=1, tile_size=32, bucket_budget=64)
            self.index = LSHIndex(points, config)
        self.centre = points.mean(0) if self.small and points.shape[0] else None

    def _blocked(self, queries: torch.Tensor, k: int, skip_self: bool) -> KNNResult:
        """Exact kNN by blocks of query rows (distances of centred points, ``cdist`` then
        ``topk``); ``skip_self``: the queries are the points, each excluding itself."""
        x = self.points - self.centre
        qc = queries - self.centre
        n = x.shape[0]
        kk = min(k, n - 1 if skip_self else n)
        dists, idx = [], []
        for s in range(0, qc.shape[0], _ROWS):
            d = torch.cdist(qc[s : s + _ROWS], x)
            if skip_self:
                rows = torch.arange(d.shape[0], device=d.device)
                d[rows, rows + s] = float("inf")
            v, i = d.topk(kk, dim=1, largest=False, sorted=True)
            dists.append(v)
            idx.append(i)
        v, i = torch.cat(dists), torch.cat(idx)
        if kk < k:  # fewer points than k: pad as knn_brute does
            pad = k - kk
            v = torch.cat([v, v.new_full((v.shape[0], pad), float("inf"))], 1)
            i = torch.cat([i, i.new_full((i.shape[0], pad), -1)], 1)
        return KNNResult(v, i)

    def all_knn(self, k: int) -> KNNResult:
        n = self.points.shape[0]
        k = min(k, n - 1)
        if k < 1:
            device = self.points.device
            return KNNResult(
                torch.empty(n, 0, dtype=self.points.dtype, device=device),
                torch.empty(n, 0, dtype=torch.int64, device=device),
            )
        if self.index is not None:
            return self.index.all_knn(k)
        if self.small:
            return self._blocked(self.points, k, skip_self=True)
        return knn_brute(self.points, k)

    def query(self, queries: torch.Tensor, k: int, with_dists: bool = False):
        n = self.points.shape[0]
        if n == 0 or queries.shape[0] == 0:
            idx = torch.full((queries.shape[0], k), -1, dtype=torch.int64, device=queries.device)
            inf = torch.full(idx.shape, float("inf"), dtype=queries.dtype, device=queries.device)
            res = KNNResult(inf, idx)
        elif self.index is not None:
            res = self.index.query(queries, k)
        elif self.small:
            res = self._blocked(queries, k, skip_self=False)
        else:
            res = knn_brute(self.points, k, queries)
        return res if with_dists else res.idx


class Roadmaps:
    """Roadmaps of P problems that share samples and kNN candidates (P = 1 for ``PRM``).

    Milestones are the samples valid in at least one problem (U of them); ``member[p, u]`` says
    whether milestone u is valid in problem p. Vertex ``p * U + u`` of the block-diagonal graph
    is milestone u in problem p. Undirected edges are stored once as (problem, u < v) with their
    cost and check state (unknown / valid / invalid).
    """

    def __init__(self, space: ConfigSpace, validity: Validity, config: PRMConfig):
        self.space, self.validity, self.config = space, validity, config
        # a MotionCertifier, set by the planner when it has a checker
        self.certify: MotionCertifier | None = None
        self.num_problems = validity.num_problems
        self.resolution = config.resolution if config.resolution is not None else space.resolution
        self.method = config.knn_method
        device, dtype = space.device, space.dtype
        self.samples_drawn = 0
        self.focus_drawn = 0
        self.rounds = 0
        self.milestones = torch.empty(0, space.dof, dtype=dtype, device=device)
        self.member = torch.empty(self.num_problems, 0, dtype=torch.bool, device=device)
        self.eu = torch.empty(0, dtype=torch.int64, device=device)
        self.ev = torch.empty(0, dtype=torch.int64, device=device)
        self.ep = torch.empty(0, dtype=torch.int64, device=device)
        self.cost = torch.empty(0, dtype=dtype, device=device)
        self.state = torch.empty(0, dtype=torch.int8, device=device)
        # bit 0 (PROVEN): a valid edge is certified; with a certifier, non-lazy roadmaps check
        # their edges at the resolution (cheap, early exits) and certify only the edges of
        # found paths. Bit 1 (SCREENED): an unknown edge passed the lazy coarse screen
        self.proven = torch.empty(0, dtype=torch.int8, device=device)
        self.suspect = torch.empty(0, dtype=torch.int8, device=device)  # witnesses near, <= 3
        self.embed_length = torch.empty(0, dtype=dtype, device=device)
        self.witnesses = torch.empty(0, space.dof, dtype=dtype, device=device)
        self.graph: Graph | None = None
        self.entry_of: torch.Tensor | None = None
        self.neighbours: Neighbours | None = None
        self.stats = {"states": 0}

    # -- building --

    @property
    def num_milestones(self) -> int:
        """Samples valid in at least one problem (the vertices of each problem's graph)."""
        return self.milestones.shape[0]

    def candidate_k(self) -> int:
        """kNN candidates per milestone: k, or more when problems keep only part of them."""
        k = self.config.k
        if self.num_problems == 1 or self.num_milestones == 0:
            return k
        frac = float(self.member.float().mean(1).min().clamp(min=1e-3))
        return min(max(k, math.ceil(k / frac)), 4 * k)

    def grow(
        self,
        count: int,
        timer: PhaseTimer,
        deadline: float | None,
        focus: torch.Tensor | None = None,
        trees: TreeNodes | None = None,
    ) -> None:
        """Draw ``count`` more samples, keep the valid ones, relink, and (non-lazy) check edges.

        ``focus`` (F, dof): configurations (unsolved starts and goals) around which
        ``config.focus_samples`` extra samples each are drawn, at log-uniform distances from
        twice the resolution to a tenth of the space's diameter: a start or goal in a cramped
        spot then gets milestones it can reach. ``trees``: the configurations likely connected
        to each focus row (``tree`` in [0, F)), from which
        ``config.tree_samples`` more each are grown (see :class:`PRMConfig`).
        """
        space, device = self.space, self.space.device
        if deadline is not None and time.perf_counter() > deadline:
            raise BudgetExceeded  # before anything changes: the roadmap stays as it was
        with timer("sampling"):
            index = torch.arange(self.samples_drawn, self.samples_drawn + count, device=device)
            q = space.sample(index, self.config.seed)
            lottery = hash_uniform(self.config.seed, index, 1, stream=13)[:, 0]
            per, per_tree = self.config.focus_samples, self.config.tree_samples
            if trees is None:
                per_tree = 0
            if focus is not None and focus.shape[0] > 0:  # at most half the round's samples
                cap = max(8, count // (2 * focus.shape[0]))
                if per + per_tree > cap:
                    per, per_tree = (
                        cap * per // (per + per_tree),
                        cap * per_tree // (per + per_tree),
                    )
            extra = []
            if focus is not None and focus.shape[0] > 0 and per > 0:
                extra.append(self._focus_samples(focus, per))
            if focus is not None and focus.shape[0] > 0 and per_tree > 0:
                extra.append(self._tree_samples(*trees, focus.shape[0], per_tree))
            for near, near_index in extra:
                q = torch.cat([q, near])
                lottery = torch.cat(
                    [lottery, hash_uniform(self.config.seed, near_index, 1, stream=14)[:, 0]]
                )
        self.samples_drawn += count
        with timer("collision"):
            ok = self.validity.all_problems(q)  # (P, count)
            keep = ok.any(0)
            self.milestones = torch.cat([self.milestones, q[keep]])
            self.member = torch.cat([self.member, ok[:, keep]], 1)
            if self.config.witness_penalty > 0:
                # some samples invalid everywhere stay as witnesses of blocked space: up to a
                # quarter as many as the valid ones, drawn by a counter-based lottery
                share = min(1.0, 0.25 * int(keep.sum()) / max(int((~keep).sum()), 1))
                self.witnesses = torch.cat([self.witnesses, q[~keep & (lottery < share)]])
        self.rounds += 1
        with timer("knn"):
            self.neighbours = Neighbours(
                space.embed(self.milestones), self.method, self.config.lsh_config
            )
            kc = self.candidate_k()
            nbr = self.neighbours.all_knn(kc)
        with timer("graph"):
            self._link(nbr.idx, nbr.dists)
        if not self.config.lazy:
            self.check_unknown_edges(timer, deadline)
        with timer("graph"):
            self.build_graph()

    def _step_range(self) -> tuple[float, float]:
        """Log of the smallest and largest step of focus and tree samples."""
        return (
            math.log(2.0 * self.resolution),
            math.log(max(0.1 * self.space.extent, 4.0 * self.resolution)),
        )

    def _focus_samples(self, focus: torch.Tensor, per: int) -> tuple[torch.Tensor, torch.Tensor]:
        space, dof = self.space, self.space.dof
        n = focus.shape[0] * per
        index = torch.arange(self.focus_drawn, self.focus_drawn + n, device=focus.device)
        self.focus_drawn += n
        u = hash_uniform(self.config.seed, index, 2 * dof + 1, stream=11, dtype=space.dtype)
        noise = torch.sqrt(-2.0 * torch.log1p(-u[:, :dof])) * torch.cos(2 * math.pi * u[:, dof:-1])
        lo, hi = self._step_range()
        scale = torch.exp(lo + u[:, -1] * (hi - lo))
        return space.perturb(focus.repeat_interleave(per, 0), noise, scale), index

    def _tree_samples(
        self, nodes: torch.Tensor, tree: torch.Tensor, num_trees: int, per: int, cap: int = 512
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``per`` samples per tree: a step from its node nearest a uniform random target
        toward it (nodes (N, dof), tree (N,) in [0, num_trees); at most ``cap`` nodes of a tree,
        drawn by lottery, compete)."""
        space, device = self.space, nodes.device
        n = num_trees * per
        index = torch.arange(self.focus_drawn, self.focus_drawn + n, device=device)
        self.focus_drawn += n
        target = space.sample(index, self.config.seed ^ 0x7E4A5EED)
        # nodes of each tree in a padded (num_trees, width) table, in lottery order
        ticket = hash_uniform(
            self.config.seed,
            torch.arange(tree.numel(), device=device),
            1,
            stream=16,
            dtype=torch.float64,
        )[:, 0]
        order = torch.argsort(tree.to(torch.float64) + ticket)  # by tree, shuffled within
        tree_sorted = tree[order]
        counts = torch.bincount(tree_sorted, minlength=num_trees)
        rank = (
            torch.arange(tree.numel(), device=device)
            - (torch.cumsum(counts, 0) - counts)[tree_sorted]
        )
        keep = rank < cap
        width = max(1, min(cap, int(counts.max())))
        table = torch.full((num_trees, width), -1, dtype=torch.int64, device=device)
        table[tree_sorted[keep], rank[keep]] = order[keep]
        rows = table.repeat_interleave(per, 0)  # (n, width)
        d = space.distance(target[:, None, :], nodes[rows.clamp(min=0)])
        d = d.masked_fill(rows < 0, float("inf"))
        dist, j = d.min(1)
        near = nodes[rows.gather(1, j[:, None]).squeeze(1).clamp(min=0)]
        u = hash_uniform(self.config.seed, index, 1, stream=15, dtype=space.dtype)[:, 0]
        lo, hi = self._step_range()
        step = torch.exp(lo + u * (hi - lo))
        t = (step / dist.clamp(min=1e-12)).clamp(max=1.0)
        return space.interpolate(near, target, t), index

    def components(self, screened: bool = False) -> torch.Tensor:
        """(P * U,) int64 label of each vertex: the smallest vertex joined to it by edges
        known valid (and, with ``screened``, unknown edges that passed the coarse screen);
        min-label propagation with pointer jumping, a host sync per sweep."""
        u_count = self.num_milestones
        label = torch.arange(self.num_problems * u_count, device=self.space.device)
        good = self.state == VALID
        if screened:
            good |= (self.state == UNKNOWN) & ((self.proven & SCREENED) != 0)
        valid = good.nonzero().squeeze(1)
        if valid.numel() == 0:
            return label
        a = self.ep[valid] * u_count + self.eu[valid]
        b = self.ep[valid] * u_count + self.ev[valid]
        while True:
            new = label.clone()
            new.scatter_reduce_(0, a, label[b], "amin")
            new.scatter_reduce_(0, b, label[a], "amin")
            new = new[new]
            if torch.equal(new, label):
                return label
            label = new

    def _link(self, nbr: torch.Tensor, nbr_dist: torch.Tensor) -> None:
        """Edges from the kNN lists (N, kc): per problem the first k candidates valid in it,
        symmetric, deduplicated, merged with the old edges (their states kept).

        An edge is *suspect* when one of its milestone's nearest witnesses lies inside the
        ellipse ``d(u, w) + d(w, v) <= 1.25 d(u, v)`` around it (distances in the kNN
        embedding): it likely crosses blocked space, and the search prices it up.
        """
        n_count, kc = nbr.shape
        device = nbr.device
        k = self.config.k
        self.graph, self.entry_of = None, None  # edge ids change: the old graph is stale
        found = nbr >= 0
        safe = nbr.clamp(min=0)
        if self.num_problems == 1:
            edge = found[None]
        else:
            edge = self.member[:, :, None] & self.member[:, safe] & found[None]  # (P, N, kc)
            edge &= torch.cumsum(edge, -1) <= k
        p, row, col = edge.nonzero(as_tuple=True)
        a, b = row, nbr[row, col]
        if self.config.witness_penalty > 0 and self.witnesses.shape[0] > 0 and kc > 0:
            flag = self._suspects(nbr, nbr_dist)[row, col]
        else:
            flag = torch.zeros_like(a, dtype=torch.bool)
        lo, hi = torch.minimum(a, b), torch.maximum(a, b)
        keys = (p * n_count + lo) * n_count + hi
        old_keys = (self.ep * n_count + self.eu) * n_count + self.ev
        all_keys = torch.cat([old_keys, keys])
        zeros = torch.zeros(keys.shape[0], dtype=torch.int8, device=device)
        all_state = torch.cat([self.state, zeros])
        all_flag = torch.cat([self.suspect, flag.to(torch.int8)])
        all_proven = torch.cat([self.proven, zeros])
        uniq, inverse = torch.unique(all_keys, return_inverse=True)
        state = torch.zeros(uniq.shape[0], dtype=torch.int8, device=device)
        state.scatter_reduce_(0, inverse, all_state, "amax")
        sus = torch.zeros(uniq.shape[0], dtype=torch.int8, device=device)
        sus.scatter_reduce_(0, inverse, all_flag, "amax")
        proven = torch.zeros(uniq.shape[0], dtype=torch.int8, device=device)
        proven.scatter_reduce_(0, inverse, all_proven, "amax")
        self.proven = proven
        self.ep = uniq // (n_count * n_count)
        rest = uniq % (n_count * n_count)
        self.eu, self.ev = rest // n_count, rest % n_count
        self.state, self.suspect = state, sus
        self.cost = self.space.distance(self.milestones[self.eu], self.milestones[self.ev])
        x = self.neighbours.points
        self.embed_length = (x[self.eu] - x[self.ev]).square().sum(-1).sqrt()

    def _suspects(self, nbr: torch.Tensor, nbr_dist: torch.Tensor, slots: int = 4) -> torch.Tensor:
        """(N, kc) bool: candidate edges with one of the ``slots`` nearest witnesses of their
        milestone inside their ellipse."""
        x = self.neighbours.points
        wx = self.space.embed(self.witnesses)
        slots = min(slots, wx.shape[0])
        near = Neighbours(wx, self.method, self.config.lsh_config).query(x, slots, with_dists=True)
        n_count, kc = nbr.shape
        safe = nbr.clamp(min=0)
        suspect = torch.zeros(n_count, kc, dtype=torch.bool, device=nbr.device)
        step = max(1, (1 << 24) // max(1, kc * x.shape[1]))
        for a in range(0, n_count, step):  # row chunks bound the (rows, kc, E) block
            rows = slice(a, min(a + step, n_count))
            xv = x[safe[rows]]  # (rows, kc, E)
            for j in range(slots):
                w = near.idx[rows, j]
                xw = wx[w.clamp(min=0)]  # (rows, E)
                d_wv = (xv - xw[:, None, :]).square().sum(-1).sqrt()
                inside = near.dists[rows, j, None] + d_wv <= 1.25 * nbr_dist[rows]
                suspect[rows] |= inside & (w >= 0)[:, None]
        return suspect & (nbr >= 0)

    def _penalty(self, edges: torch.Tensor) -> torch.Tensor:
        """Search-weight factor of edges: (1 + witness_penalty) per witness near them (at most
        three), 1 once they are known valid."""
        count = self.suspect[edges].to(self.cost.dtype).clamp(max=3)
        count = torch.where(self.state[edges] == VALID, torch.zeros_like(count), count)
        return (1.0 + self.config.witness_penalty) ** count

    def add_witnesses(self, states: torch.Tensor) -> torch.Tensor | None:
        """Configurations found invalid while checking: every unchecked edge with one of them
        inside its ellipse gets dearer. Returns the graph entries whose weight rose."""
        cfg = self.config
        if not cfg.learn_witnesses or cfg.witness_penalty == 0 or states.shape[0] == 0:
            return None
        if self.graph is None:
            return None
        x = self.neighbours.points
        xw = self.space.embed(states[:64])
        d = torch.cdist(x, xw)  # (U, W)
        # only edges with an endpoint within 1.25 x the longest edge can hold a witness
        reach = 1.25 * float(self.embed_length.max()) if self.embed_length.numel() else 0.0
        near = (d < reach).any(1)
        cand = ((near[self.eu] | near[self.ev]) & (self.state == UNKNOWN)).nonzero().squeeze(1)
        if cand.numel() == 0:
            return None
        eu, ev = self.eu[cand], self.ev[cand]
        inside = ((d[eu] + d[ev]) <= 1.25 * self.embed_length[cand, None]).sum(1)
        hit = (inside > 0) & (self.suspect[cand] < 3)
        edges, inside = cand[hit], inside[hit]
        if edges.numel() == 0:
            return None
        self.suspect[edges] = (self.suspect[edges] + inside.clamp(max=3).to(torch.int8)).clamp(
            max=3
        )
        entries = self.entry_of[edges].reshape(-1)
        ok = entries >= 0
        entries = entries[ok]
        factor = self._penalty(edges).repeat_interleave(2)[ok]
        self.graph.weight[entries] = torch.where(
            torch.isinf(self.graph.weight[entries]),
            self.graph.weight[entries],
            self.cost[edges].repeat_interleave(2)[ok].clamp(min=1e-12) * factor,
        )
        return entries

    def build_graph(self) -> None:
        """CSR over all problems' vertices, from every edge not known to be blocked."""
        u_count = self.num_milestones
        keep = (self.state != INVALID).nonzero().squeeze(1)
        base = self.ep[keep] * u_count
        weight = self.cost[keep].clamp(min=1e-12)
        weight = weight * self._penalty(keep)
        graph = graph_from_edges(
            self.num_problems * u_count,
            base + self.eu[keep],
            base + self.ev[keep],
            weight,
            check=False,
        )
        graph = graph._replace(edge_id=keep[graph.edge_id])
        entry_of = torch.full((self.state.shape[0], 2), -1, dtype=torch.int64, device=keep.device)
        order = torch.argsort(graph.edge_id, stable=True)
        entry_of[graph.edge_id[order].view(-1, 2)[:, 0]] = order.view(-1, 2)
        self.graph, self.entry_of = graph, entry_of

    def check_edges(self, edges: torch.Tensor, resolution: float, deadline) -> torch.Tensor:
        """(E,) bool: roadmap edges ``edges`` valid at states ``resolution`` apart."""
        return check_motions(
            self.space,
            self.validity,
            self.milestones[self.eu[edges]],
            self.milestones[self.ev[edges]],
            resolution,
            problem=self.ep[edges] if self.validity.stacked else None,
            batch_size=self.config.batch_size,
            deadline=deadline,
            stats=self.stats,
            check=False,
        )

    def check_unknown_edges(self, timer: PhaseTimer, deadline: float | None) -> None:
        todo = (self.state == UNKNOWN).nonzero().squeeze(1)
        if todo.numel() == 0:
            return
        with timer("local_planning"):
            ok = self.check_edges(todo, self.resolution, deadline)
            self.set_edge_states(todo, ok)  # valid at the resolution; certified when used

    def unproven(self, edges: torch.Tensor) -> torch.Tensor:
        """(n,) bool: valid edges to check again before a path may use them: marks read from
        a file (:data:`CLAIMED`), and with a certifier the edges not yet certified."""
        bits = self.proven[edges]
        todo = (bits & CLAIMED) != 0
        if self.certify is not None:
            todo |= (bits & PROVEN) == 0
        return (self.state[edges] == VALID) & todo

    def set_edge_states(
        self, edges: torch.Tensor, ok: torch.Tensor, proven: bool = False
    ) -> torch.Tensor | None:
        """Record check results (``proven``: the valid ones are certified); block the graph
        entries of invalid edges and return them."""
        self.state[edges] = torch.where(ok, VALID, INVALID).to(torch.int8)
        self.proven[edges] &= ~CLAIMED  # checked here: no longer a claim
        if proven:
            self.proven[edges[ok]] = PROVEN
        if self.graph is None:
            return None
        blocked = self.entry_of[edges].masked_fill(ok[:, None], -1).reshape(-1)
        blocked = blocked[blocked >= 0]
        self.graph.weight[blocked] = float("inf")
        return blocked

    def record_checks(
        self,
        edges: torch.Tensor,
        checked: torch.Tensor,
        screened: torch.Tensor,
        ok: torch.Tensor,
        proven: bool = False,
    ) -> None:
        """Record check results with no host read: edges (n,) where ``checked`` (valid or
        blocked; ``proven``: the valid ones are certified) or ``screened`` (coarse: a pass marks
        :data:`SCREENED` and leaves the edge unknown, a failure blocks it); each edge at most
        once among them. The graph entries of blocked edges get an infinite weight."""
        e_count = self.state.shape[0]
        bad = (checked | screened) & ~ok
        decided = checked | bad
        at = torch.where(checked | screened, edges, e_count)  # the rest write a spare slot
        state = torch.cat([self.state, self.state.new_zeros(1)])
        new = torch.where(ok, VALID, INVALID).to(state.dtype)
        state[at] = torch.where(decided, new, state[edges])
        self.state.copy_(state[:e_count])
        bits = self.proven[edges]
        bits = torch.where(decided, bits & ~CLAIMED, bits)  # checked here: no longer a claim
        bits = torch.where(screened & ok, bits | SCREENED, bits)
        if proven:
            bits = torch.where(checked & ok, PROVEN, bits)
        store = torch.cat([self.proven, self.proven.new_zeros(1)])
        store[at] = bits
        self.proven.copy_(store[:e_count])
        if self.graph is None:
            return
        weight = self.graph.weight
        entries = self.entry_of[edges]  # (n, 2)
        sink = torch.where(bad[:, None] & (entries >= 0), entries, weight.shape[0])
        cut = torch.zeros(weight.shape[0] + 1, dtype=torch.bool, device=weight.device)
        cut[sink.reshape(-1)] = True
        weight.masked_fill_(cut[:-1], float("inf"))

    # -- persistence --

    def state_dict(self) -> dict:
        return {
            "samples_drawn": self.samples_drawn,
            "focus_drawn": self.focus_drawn,
            "rounds": self.rounds,
            "milestones": self.milestones,
            "member": self.member,
            "edges": torch.stack([self.ep, self.eu, self.ev]),
            "cost": self.cost,
            "state": self.state,
            "proven": self.proven,
            "suspect": self.suspect,
            "witnesses": self.witnesses,
        }

    def load_state_dict(self, state: dict, *, trusted: bool = False, same_world: bool = True):
        """Restore a roadmap from :meth:`state_dict` (its structure validated by the caller).

        Unless ``trusted`` (a state this process made), what it says about validity becomes a
        claim: milestones invalid under this planner's validity are dropped (with their edges),
        and edges marked valid or certified get the :data:`CLAIMED` bit, so they are checked
        again before a path uses them. ``same_world=False`` (the state was built for another
        world) also drops its blocked-edge marks, screens and witnesses.
        """
        device, dtype = self.space.device, self.space.dtype
        # copies: the planner updates its marks in place, and another planner (or the caller)
        # may hold the same tensors
        state = {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in state.items()}
        self.samples_drawn = int(state["samples_drawn"])
        self.focus_drawn = int(state.get("focus_drawn", 0))
        self.rounds = int(state["rounds"])
        self.milestones = state["milestones"].to(device=device, dtype=dtype)
        self.member = state["member"].to(device)
        self.ep, self.eu, self.ev = state["edges"].to(device).unbind(0)
        self.state = state["state"].to(device)
        proven = state.get("proven")
        self.proven = torch.zeros_like(self.state) if proven is None else proven.to(device)
        self.suspect = state["suspect"].to(device)
        self.witnesses = state["witnesses"].to(device=device, dtype=dtype)
        if not trusted:
            self._claim(same_world)
        self.cost = self.space.distance(self.milestones[self.eu], self.milestones[self.ev])
        self.neighbours = Neighbours(
            self.space.embed(self.milestones), self.method, self.config.lsh_config
        )
        x = self.neighbours.points
        self.embed_length = (x[self.eu] - x[self.ev]).square().sum(-1).sqrt()
        self.build_graph()

    def _claim(self, same_world: bool) -> None:
        """Turn a loaded state's validity marks into claims (see :meth:`load_state_dict`)."""
        ok = self.validity.all_problems(self.milestones)[0] & self.space.contains(self.milestones)
        if not bool(ok.all()):  # drop invalid milestones and their edges, renumbering the rest
            new_index = torch.cumsum(ok, 0) - 1
            keep = ok[self.eu] & ok[self.ev]
            self.milestones = self.milestones[ok]
            self.ep, self.eu, self.ev = (
                self.ep[keep],
                new_index[self.eu[keep]],
                new_index[self.ev[keep]],
            )
            self.state, self.proven, self.suspect = (
                self.state[keep],
                self.proven[keep],
                self.suspect[keep],
            )
        self.member = torch.ones(1, self.num_milestones, dtype=torch.bool, device=ok.device)
        valid = self.state == VALID
        self.proven = torch.where(valid, self.proven | CLAIMED, self.proven & ~CLAIMED)
        self.proven = torch.where(valid, self.proven & ~SCREENED, self.proven)
        if not same_world:
            self.state = torch.where(self.state == INVALID, UNKNOWN, self.state).to(torch.int8)
            self.proven &= ~SCREENED
            self.suspect = torch.zeros_like(self.suspect)
            self.witnesses = self.witnesses[:0]

    def confirm_claims(self, timer: PhaseTimer, deadline: float | None) -> int:
        """Check every edge whose valid mark is a claim now, at the resolution; returns how
        many were found blocked. Certified marks are dropped (edges are certified on use)."""
        todo = ((self.state == VALID) & ((self.proven & CLAIMED) != 0)).nonzero().squeeze(1)
        if todo.numel() == 0:
            return 0
        with timer("local_planning"):
            ok = self.check_edges(todo, self.resolution, deadline)
            self.proven[todo] &= ~PROVEN
            self.set_edge_states(todo, ok)
        return int((~ok).sum())
