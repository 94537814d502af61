"""Roadmap graphs in CSR form and batched shortest paths on the device.

:class:`Graph` holds a directed graph as CSR tensors (every undirected roadmap edge appears once
per direction). :func:`shortest_paths` answers R rows of queries at once: each row is a set of
sources with start costs (a multi-source search), and optionally sets of targets to reach, one set
per *group* of vertices (with several problems stacked block-diagonally, group = problem). It
relaxes edges with ``scatter_reduce(amin)`` in sweeps until no distance changes (Bellman-Ford):

- ``"frontier"`` sweeps relax only the out-edges of vertices whose distance changed in the last
  sweep (work proportional to what changes, best on CPU);
- ``"dense"`` sweeps relax every edge of every row (no compaction; convergence is read once per
  block of sweeps, the blocks doubling; best on a GPU).

With targets, a vertex whose ``dist + heuristic`` cannot beat the best target cost found so far is
not expanded (A*-style pruning; with an admissible, consistent heuristic such as the metric
distance to the goal the costs stay exact). ``delta`` turns the frontier sweeps into
delta-stepping: only dirty vertices within ``delta`` of the row's smallest tentative ``f`` are
expanded, which trades more sweeps for fewer re-expansions.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from torchplan._segments import segments
from torchplan.errors import InputError, check_tensor, describe
from torchplan.planners.dense_search import DenseSearch, goal_costs, start_costs

__all__ = [
    "Graph",
    "GraphSearch",
    "SearchResult",
    "check_graph",
    "extract_paths",
    "graph_from_edges",
    "out_entries",
    "shortest_paths",
]


class Graph(NamedTuple):
    """A directed graph in CSR form, on one device.

    Attributes:
        indptr: (V + 1,) int64; the out-edges of vertex u are entries ``indptr[u]:indptr[u+1]``.
        src: (A,) int64 tail of each entry (the row of the CSR matrix).
        dst: (A,) int64 head of each entry.
        weight: (A,) float edge lengths (> 0; ``inf`` marks an edge known to be blocked).
        edge_id: (A,) int64 the undirected edge an entry came from (see :func:`graph_from_edges`).
    """

    indptr: torch.Tensor
    src: torch.Tensor
    dst: torch.Tensor
    weight: torch.Tensor
    edge_id: torch.Tensor

    @property
    def num_vertices(self) -> int:
        return self.indptr.shape[0] - 1

    @property
    def num_entries(self) -> int:
        return self.dst.shape[0]

    def to(self, device) -> Graph:
        return Graph(*(t.to(device) for t in self))


def graph_from_edges(
    num_vertices: int,
    u: torch.Tensor,
    v: torch.Tensor,
    weight: torch.Tensor,
    *,
    symmetric: bool = True,
    check: bool = True,
) -> Graph:
    """Build a CSR graph from an edge list.

    Args:
        num_vertices: V.
        u, v: (E,) int64 endpoints in [0, V).
        weight: (E,) lengths >= 0 (``inf``: blocked; NaN is refused).
        symmetric: add every edge in both directions (an undirected roadmap); then entry
            ``edge_id`` is the index into ``u, v`` the entry came from.
        check: validate the arguments (InputError naming the bad one); False skips that.

    Returns:
        Graph with entries sorted by tail (and by head within a tail).
    """
    if check:
        name = "graph_from_edges"
        if isinstance(num_vertices, bool) or not isinstance(num_vertices, int) or num_vertices < 0:
            raise InputError(f"{name}(num_vertices): expected an int >= 0, got {num_vertices!r}")
        check_tensor(u, f"{name}(u)", shape=("E",), dtype=torch.int64)
        check_tensor(v, f"{name}(v)", shape=(u.shape[0],), dtype=torch.int64)
        check_tensor(weight, f"{name}(weight)", shape=(u.shape[0],), floating=True)
        _same_device(u.device, f"{name}", v=v, weight=weight)
        _in_range(u, f"{name}(u)", 0, num_vertices)
        _in_range(v, f"{name}(v)", 0, num_vertices)
        _check_lengths(weight, f"{name}(weight)")
    if symmetric:
        eid = torch.arange(u.shape[0], device=u.device)
        src, dst = torch.cat([u, v]), torch.cat([v, u])
        w, eid = torch.cat([weight, weight]), torch.cat([eid, eid])
    else:
        src, dst, w = u, v, weight
        eid = torch.arange(u.shape[0], device=u.device)
    order = torch.argsort(src * num_vertices + dst)
    src, dst, w, eid = src[order], dst[order], w[order], eid[order]
    counts = torch.bincount(src, minlength=num_vertices)
    indptr = torch.zeros(num_vertices + 1, dtype=torch.int64, device=u.device)
    indptr[1:] = torch.cumsum(counts, 0)
    return Graph(indptr, src, dst, w, eid)


def out_entries(graph: Graph, u: torch.Tensor, degree: torch.Tensor | None = None):
    """The out-entries of vertices ``u`` (n,): (owner (A,) index into ``u``, entry (A,) index
    into the graph's CSR arrays), vertex by vertex. ``degree``: their out-degrees, if known."""
    if degree is None:
        degree = graph.indptr[u + 1] - graph.indptr[u]
    owner, within = segments(degree)
    return owner, graph.indptr[u][owner] + within


class SearchResult(NamedTuple):
    """Shortest paths of R query rows.

    Attributes:
        dist: (R, V) cost of the best path found to each vertex (``inf``: not reached or pruned).
            Without targets, exact for every vertex; with targets, exact for the vertices on
            the returned best paths.
        pred: (R, V) int64 the graph entry (index into ``Graph.dst``) through which the vertex
            was last improved; -1 for a source that kept its start cost or an unreached vertex.
        goal_cost: (R, G) cost of the best path to each target set (``inf``: none found), or
            an empty (R, 0) tensor without targets.
        goal_slot: (R, G) int64 which target reached it (index into the T axis); -1 when the
            direct cost won or nothing was found.
        sweeps: number of relaxation sweeps run.
    """

    dist: torch.Tensor
    pred: torch.Tensor
    goal_cost: torch.Tensor
    goal_slot: torch.Tensor
    sweeps: int


def _same_device(device, name: str, **tensors) -> None:
    for label, t in tensors.items():
        if t is not None and t.device != device:
            raise InputError(f"{name}({label}): expected a tensor on {device}, got {describe(t)}")


def _in_range(x: torch.Tensor, name: str, low: int, high: int) -> None:
    """Values of the int tensor ``x`` in [low, high) (one host sync)."""
    if x.numel() == 0:
        return
    lo, hi = int(x.min()), int(x.max())
    if lo < low or hi >= high:
        raise InputError(f"{name}: expected values in [{low}, {high}), got [{lo}, {hi}]")


def _check_lengths(w: torch.Tensor, name: str) -> None:
    """Lengths and costs: >= 0 (inf allowed: blocked); NaN and negative values refused."""
    if w.numel() and not bool((w >= 0).all()):
        bad = int((~(w >= 0)).sum())
        raise InputError(f"{name}: expected values >= 0 (inf: blocked), got {bad} NaN or negative")


def _check_costs(c: torch.Tensor | None, name: str, shape: tuple, device) -> None:
    """Start, target and direct costs: floating, of ``shape``, no NaN (inf disables)."""
    if c is None:
        return
    check_tensor(c, name, shape=shape, floating=True)
    if c.device != device:
        raise InputError(f"{name}: expected a tensor on {device}, got {describe(c)}")
    if c.numel() and bool(torch.isnan(c).any()):
        raise InputError(f"{name}: expected numbers (inf disables one), got NaN in {describe(c)}")


def check_graph(graph: object, name: str) -> Graph:
    """``graph`` if it is a well-formed :class:`Graph` (CSR arrays that agree, heads in range,
    weights >= 0 or inf), else an InputError naming ``name`` and the fault."""
    if not isinstance(graph, Graph):
        raise InputError(f"{name}: expected a Graph (see graph_from_edges), got {describe(graph)}")
    check_tensor(graph.indptr, f"{name}.indptr", shape=("V+1",), dtype=torch.int64)
    if graph.indptr.shape[0] < 1:
        raise InputError(f"{name}.indptr: expected at least one value (V + 1), got none")
    a = graph.dst.shape[0]
    for label in ("src", "dst", "edge_id"):
        check_tensor(getattr(graph, label), f"{name}.{label}", shape=(a,), dtype=torch.int64)
    check_tensor(graph.weight, f"{name}.weight", shape=(a,), floating=True)
    device = graph.indptr.device
    _same_device(device, name, src=graph.src, dst=graph.dst, weight=graph.weight)
    v = graph.num_vertices
    degree = graph.indptr[1:] - graph.indptr[:-1]
    if int(graph.indptr[0]) != 0 or int(graph.indptr[-1]) != a or bool((degree < 0).any()):
        raise InputError(
            f"{name}.indptr: expected non-decreasing offsets from 0 to {a} (the entries)"
        )
    tails = torch.repeat_interleave(torch.arange(v, device=device), degree, output_size=a)
    if not torch.equal(tails, graph.src):
        raise InputError(f"{name}.src: expected the tail of each entry, as indptr orders them")
    _in_range(graph.dst, f"{name}.dst", 0, v)
    _check_lengths(graph.weight, f"{name}.weight")
    return graph


def _check_search_args(graph, sources, source_cost, targets, target_cost, name, check=True):
    if check:
        check_graph(graph, f"{name}(graph)")
    check_tensor(sources, f"{name}(sources)", shape=("R", "S"), dtype=torch.int64)
    r_count = sources.shape[0]
    device, dtype = graph.weight.device, graph.weight.dtype
    if check:
        _same_device(device, name, sources=sources)
        _in_range(sources, f"{name}(sources)", -1, graph.num_vertices)
        _check_costs(source_cost, f"{name}(source_cost)", tuple(sources.shape), device)
    if source_cost is None:
        source_cost = torch.zeros(sources.shape, dtype=dtype, device=device)
    if source_cost.shape != sources.shape:
        raise InputError(
            f"{name}(source_cost): expected shape {tuple(sources.shape)} like sources, "
            f"got {describe(source_cost)}"
        )
    if targets is not None:
        check_tensor(targets, f"{name}(targets)", shape=(r_count, "G", "T"), dtype=torch.int64)
        if check:
            _same_device(device, name, targets=targets)
            _in_range(targets, f"{name}(targets)", -1, graph.num_vertices)
            _check_costs(target_cost, f"{name}(target_cost)", tuple(targets.shape), device)
        if target_cost is None:
            target_cost = torch.zeros(targets.shape, dtype=dtype, device=device)
    return source_cost, target_cost


def _check_search_extras(graph, sources, targets, direct_cost, vertex_group, heuristic, name):
    """The optional arguments of a search: shapes, ranges, no NaN."""
    r_count, v_count = sources.shape[0], graph.num_vertices
    groups = 1 if targets is None else targets.shape[1]
    device = graph.weight.device
    if targets is None and direct_cost is not None:
        raise InputError(f"{name}(direct_cost): needs targets (a direct cost per target set)")
    _check_costs(direct_cost, f"{name}(direct_cost)", (r_count, groups), device)
    if vertex_group is not None:
        check_tensor(vertex_group, f"{name}(vertex_group)", shape=(v_count,), dtype=torch.int64)
        _same_device(device, name, vertex_group=vertex_group)
        _in_range(vertex_group, f"{name}(vertex_group)", 0, groups)
    if heuristic is not None:
        check_tensor(heuristic, f"{name}(heuristic)", shape=(r_count, v_count), floating=True)
        _same_device(device, name, heuristic=heuristic)
        _check_lengths(heuristic, f"{name}(heuristic)")


def _check_sweep_args(delta, max_pairs, max_sweeps, name) -> None:
    if delta is not None and (
        isinstance(delta, bool)
        or not isinstance(delta, (int, float))
        or not (math.isfinite(delta) and delta > 0)
    ):
        raise InputError(f"{name}(delta): expected a positive finite number or None, got {delta!r}")
    if isinstance(max_pairs, bool) or not isinstance(max_pairs, int) or max_pairs < 1:
        raise InputError(f"{name}(max_pairs): expected a positive int, got {max_pairs!r}")
    if max_sweeps is not None and (
        isinstance(max_sweeps, bool) or not isinstance(max_sweeps, int) or max_sweeps < 0
    ):
        raise InputError(f"{name}(max_sweeps): expected an int >= 0 or None, got {max_sweeps!r}")


class GraphSearch:
    """A resumable frontier search: run it, raise costs or block edges, run it again.

    Takes the arguments of :func:`shortest_paths` (frontier sweeps). :meth:`update` blocks graph
    entries and raises source / target / direct costs between runs, then repairs only what
    depended on them (Ramalingam-Reps style): the vertices whose best path used a blocked entry
    or a dearer source lose their distance, and their unaffected neighbours are queued again.
    Vertices pruned by the target bound stay queued, so they are expanded once the bound rises.
    This is what makes lazy PRM's search-check-search loop cheap. :meth:`update` assumes a
    symmetric graph (every entry has its reverse), as roadmaps are. ``check=False`` skips the
    validation of the arguments (here and in :meth:`update`, :meth:`run`).
    """

    def __init__(
        self,
        graph: Graph,
        sources: torch.Tensor,
        source_cost: torch.Tensor | None = None,
        *,
        targets: torch.Tensor | None = None,
        target_cost: torch.Tensor | None = None,
        direct_cost: torch.Tensor | None = None,
        vertex_group: torch.Tensor | None = None,
        heuristic: torch.Tensor | None = None,
        delta: float | None = None,
        max_pairs: int = 1 << 22,
        check: bool = True,
    ) -> None:
        source_cost, target_cost = _check_search_args(
            graph, sources, source_cost, targets, target_cost, "GraphSearch", check
        )
        if check:
            _check_search_extras(
                graph, sources, targets, direct_cost, vertex_group, heuristic, "GraphSearch"
            )
            _check_sweep_args(delta, max_pairs, None, "GraphSearch")
        self.check = check
        self.graph, self.sources, self.targets = graph, sources, targets
        self.source_cost, self.target_cost, self.direct_cost = source_cost, target_cost, direct_cost
        self.delta, self.max_pairs = delta, max_pairs
        device, dtype = graph.weight.device, graph.weight.dtype
        self.r_count, self.v_count = sources.shape[0], graph.num_vertices
        self.groups = 1 if targets is None else targets.shape[1]
        self.group = (
            vertex_group
            if vertex_group is not None
            else torch.zeros(self.v_count, dtype=torch.int64, device=device)
        )
        self.h_flat = (
            heuristic.reshape(-1).to(dtype)
            if (heuristic is not None and targets is not None)
            else None
        )
        self.degree = graph.indptr[1:] - graph.indptr[:-1]
        # where each (row, vertex) finds its goal bound in goal_best.reshape(-1)
        at = torch.arange(self.r_count * self.v_count, device=device)
        self.bound_at = (
            at // max(self.v_count, 1) * self.groups + self.group[at % max(self.v_count, 1)]
        )
        # the largest out-degree sizes the sweeps' (frontier, degree) blocks: one sync here
        # instead of one per sweep for the exact count of entries
        self.d_max = int(self.degree.max()) if self.v_count else 0
        n = self.r_count * self.v_count
        self.dist = torch.full(
            (self.r_count, self.v_count), float("inf"), dtype=dtype, device=device
        )
        # predecessors and queue flags carry one spare slot at the end: writes that must not
        # land anywhere go there, so no mask has to be compacted first
        self.pred_slots = torch.full((n + 1,), -1, dtype=torch.int64, device=device)
        self.dirty_slots = torch.zeros(n + 1, dtype=torch.bool, device=device)
        self.pred = self.pred_slots[:n].view(self.r_count, self.v_count)
        self.dirty = self.dirty_slots[:n]
        self.sweeps = 0
        init = self._init_cost()
        seed = torch.isfinite(init)
        self.dist.view(-1)[seed] = init[seed]
        self.dirty[seed] = True
        self._goals()

    def _init_cost(self) -> torch.Tensor:
        """(R * V,) cheapest start cost of every vertex (inf for non-sources)."""
        return start_costs(self.sources, self.source_cost, self.v_count, self.dist.dtype)

    def _goals(self) -> None:
        self.goal_best, self.goal_slot = goal_costs(
            self.dist, self.targets, self.target_cost, self.direct_cost
        )

    def result(self) -> SearchResult:
        return SearchResult(self.dist, self.pred, self.goal_best, self.goal_slot, self.sweeps)

    def _expanding(self, flat: torch.Tensor) -> torch.Tensor:
        """(R * V,) bool: the queued vertices that expand in the next sweep: with targets,
        those whose cost (plus heuristic) can still beat their goal (the rest stay queued);
        with ``delta``, those within ``delta`` of their row's least such cost."""
        queue = self.dirty
        if self.targets is None and self.delta is None:
            return queue
        f = flat
        if self.targets is not None:
            if self.h_flat is not None:
                f = f + self.h_flat
            queue = queue & (f < self.goal_best.reshape(-1)[self.bound_at])
        if self.delta is not None:
            live = f.masked_fill(~queue, float("inf")).view(self.r_count, self.v_count)
            fmin = live.amin(1, keepdim=True)
            queue = queue & (live <= fmin + self.delta).view(-1)
        return queue

    def run(self, max_sweeps: int | None = None) -> SearchResult:
        """Sweep until no queued vertex can improve anything; returns the current result."""
        if self.check:
            _check_sweep_args(None, 1, max_sweeps, "GraphSearch.run")
        flat, v_count = self.dist.view(-1), self.v_count
        limit = max_sweeps if max_sweeps is not None else max(v_count, 1)
        done = 0
        while done < limit:  # one host sync per sweep: the vertices that expand
            idx = self._expanding(flat).nonzero().squeeze(1)
            if idx.numel() == 0:
                break
            self.dirty[idx] = False
            done += 1
            _relax_frontier(
                self.graph,
                flat,
                self.pred_slots,
                self.dirty_slots,
                idx,
                self.degree,
                self.d_max,
                v_count,
                self.max_pairs,
            )
            if self.targets is not None:
                self._goals()
        self.sweeps += done
        return self.result()

    def update(
        self,
        blocked: torch.Tensor | None = None,
        *,
        raised: torch.Tensor | None = None,
        source_cost: torch.Tensor | None = None,
        target_cost: torch.Tensor | None = None,
        direct_cost: torch.Tensor | None = None,
    ) -> None:
        """Block graph entries (weights set to inf) and/or replace costs by higher ones.

        Args:
            blocked: (K,) int64 graph entries now blocked (both directions of an edge).
            raised: (K,) int64 graph entries whose ``graph.weight`` the caller has increased.
            source_cost, target_cost, direct_cost: new costs, shaped as at construction.
        """
        graph, v_count = self.graph, self.v_count
        if self.check:
            name, a_count, device = "GraphSearch.update", graph.num_entries, graph.weight.device
            for label, entries in (("blocked", blocked), ("raised", raised)):
                if entries is not None:
                    check_tensor(entries, f"{name}({label})", shape=("K",), dtype=torch.int64)
                    _same_device(device, name, **{label: entries})
                    _in_range(entries, f"{name}({label})", 0, a_count)
            _check_costs(source_cost, f"{name}(source_cost)", tuple(self.sources.shape), device)
            if self.targets is not None:
                shape = tuple(self.targets.shape)
                _check_costs(target_cost, f"{name}(target_cost)", shape, device)
                _check_costs(direct_cost, f"{name}(direct_cost)", shape[:2], device)
            elif target_cost is not None or direct_cost is not None:
                raise InputError(f"{name}: target and direct costs need a search with targets")
        if source_cost is not None:
            self.source_cost = source_cost
        if target_cost is not None:
            self.target_cost = target_cost
        if direct_cost is not None:
            self.direct_cost = direct_cost
        pred, dist = self.pred.view(-1), self.dist.view(-1)
        init = self._init_cost()
        lost = (pred < 0) & torch.isfinite(dist) & (dist < init)  # a root whose start got dearer
        changed = [e for e in (blocked, raised) if e is not None and e.numel() > 0]
        if blocked is not None and blocked.numel() > 0:
            graph.weight[blocked] = float("inf")
        if changed:  # a vertex reached through a dearer entry loses its distance
            cut = torch.zeros(graph.num_entries, dtype=torch.bool, device=dist.device)
            cut[torch.cat(changed)] = True
            lost |= (pred >= 0) & cut[pred.clamp(min=0)]
        if bool(lost.any()):
            affected = self._subtrees(lost)
            dist.masked_fill_(affected, float("inf"))
            pred.masked_fill_(affected, -1)
            self.dirty.masked_fill_(affected, False)
            # unaffected neighbours of the affected vertices relax into them again
            idx = affected.nonzero().squeeze(1)
            if idx.numel() and self.d_max:
                u = idx % v_count
                slot = torch.arange(self.d_max, device=idx.device)
                used = slot[None, :] < self.degree[u][:, None]
                entry = (graph.indptr[u][:, None] + slot[None, :]).clamp(max=graph.num_entries - 1)
                nb = (idx // v_count)[:, None] * v_count + graph.dst[entry]
                wake = used & ~affected[nb] & torch.isfinite(dist[nb])
                self.dirty_slots[torch.where(wake, nb, dist.shape[0]).reshape(-1)] = True
        seed = torch.isfinite(init) & (init < dist)
        torch.where(seed, init, dist, out=dist)
        pred.masked_fill_(seed, -1)
        self.dirty |= seed
        self._goals()

    def _subtrees(self, roots: torch.Tensor) -> torch.Tensor:
        """(R * V,) bool: ``roots`` and every vertex whose predecessor chain reaches one."""
        pred, v_count = self.pred.view(-1), self.v_count
        row_base = torch.arange(pred.shape[0], device=pred.device) // v_count * v_count
        parent = torch.where(pred >= 0, row_base + self.graph.src[pred.clamp(min=0)], -1)
        flag = roots.clone()
        anc = parent
        while True:  # pointer jumping: after j rounds, flags have come down 2**j levels
            has = anc >= 0
            if not bool(has.any()):
                break
            safe = anc.clamp(min=0)
            flag = flag | (has & flag[safe])
            anc = torch.where(has, parent[safe], -1)
            parent = anc
        return flag


def shortest_paths(
    graph: Graph,
    sources: torch.Tensor,
    source_cost: torch.Tensor | None = None,
    *,
    targets: torch.Tensor | None = None,
    target_cost: torch.Tensor | None = None,
    direct_cost: torch.Tensor | None = None,
    vertex_group: torch.Tensor | None = None,
    heuristic: torch.Tensor | None = None,
    mode: str = "auto",
    delta: float | None = None,
    max_pairs: int = 1 << 22,
    max_sweeps: int | None = None,
    check: bool = True,
) -> SearchResult:
    """Batched shortest paths by relaxation sweeps (see the module docstring).

    Args:
        graph: the graph, V vertices.
        sources: (R, S) int64 source vertices of each row; -1 pads.
        source_cost: (R, S) start costs (default 0); ``inf`` disables a source.
        targets: (R, G, T) int64 target vertices per row and group; -1 pads. None: compute
            distances to every vertex.
        target_cost: (R, G, T) cost added on arriving at a target (default 0).
        direct_cost: (R, G) cost of a path that uses no graph vertex (default none).
        vertex_group: (V,) int64 group of each vertex in [0, G): which target set bounds its
            pruning. Default: all in group 0.
        heuristic: (R, V) admissible lower bound on the remaining cost from each vertex to its
            group's targets, or None (0). Only used with targets.
        mode: ``"frontier"``, ``"dense"`` or ``"auto"`` (dense on CUDA, frontier elsewhere).
        delta: delta-stepping bucket width for frontier sweeps (None: expand every dirty vertex).
        max_pairs: budget of (row, edge) pairs relaxed at once (memory bound).
        max_sweeps: stop after this many sweeps (default: no limit; Bellman-Ford needs at most
            V - 1).
        check: validate the arguments (InputError naming the bad one); False skips that.

    Returns:
        SearchResult.
    """
    if check:
        name = "shortest_paths"
        _check_search_args(graph, sources, source_cost, targets, target_cost, name)
        _check_search_extras(graph, sources, targets, direct_cost, vertex_group, heuristic, name)
        _check_sweep_args(delta, max_pairs, max_sweeps, name)
    device = graph.weight.device
    if mode == "auto":
        mode = "dense" if device.type == "cuda" else "frontier"
    if not isinstance(mode, str) or mode not in ("frontier", "dense"):
        raise InputError(
            f"shortest_paths(mode): expected 'auto', 'frontier' or 'dense', got {mode!r}"
        )
    source_cost, target_cost = _check_search_args(
        graph, sources, source_cost, targets, target_cost, "shortest_paths", False
    )
    common = {
        "targets": targets,
        "target_cost": target_cost,
        "direct_cost": direct_cost,
        "vertex_group": vertex_group,
        "heuristic": heuristic,
    }
    if mode == "frontier":
        search = GraphSearch(
            graph, sources, source_cost, delta=delta, max_pairs=max_pairs, check=False, **common
        )
        return search.run(max_sweeps)
    dense = DenseSearch(graph, sources, source_cost, **common)
    limit = max_sweeps if max_sweeps is not None else max(graph.num_vertices, 1)
    block = 8
    while dense.sweeps < limit:  # one host read per block; blocks double
        changed = dense.sweep(min(block, limit - dense.sweeps))
        if not bool(changed):
            break
        block *= 2
    return SearchResult(dense.dist, dense.pred, dense.goal_best, dense.goal_slot, dense.sweeps)


def _relax_frontier(graph, flat, pred_slots, dirty_slots, idx, degree, d_max, v_count, max_pairs):
    """Relax the out-edges of the (row, vertex) pairs ``idx`` (flat indices), in blocks of
    (vertices, ``d_max``) entry slots of at most ``max_pairs``; no host sync.

    Slots past a vertex's degree, and candidates that improve nothing, write their
    predecessor and queue flag into the spare last slot of ``pred_slots`` / ``dirty_slots``.
    """
    if d_max == 0 or idx.numel() == 0:
        return
    spare = flat.shape[0]
    last = graph.num_entries - 1
    slot = torch.arange(d_max, device=idx.device)
    step = max(1, max_pairs // d_max)
    for a in range(0, idx.numel(), step):
        part = idx[a : a + step]
        u = part % v_count
        used = slot[None, :] < degree[u][:, None]  # (n, d_max)
        entry = (graph.indptr[u][:, None] + slot[None, :]).clamp(max=last)
        cand = flat[part][:, None] + graph.weight[entry]
        target = (part // v_count)[:, None] * v_count + graph.dst[entry]
        better = used & (cand < flat[target])
        cand = cand.masked_fill(~better, float("inf"))
        flat.scatter_reduce_(0, target.reshape(-1), cand.reshape(-1), "amin")
        win = better & (cand == flat[target])
        sink = torch.where(win, target, spare).reshape(-1)
        pred_slots.scatter_reduce_(0, sink, entry.reshape(-1), "amin", include_self=False)
        dirty_slots[sink] = True


def extract_paths(
    graph: Graph,
    pred: torch.Tensor,
    rows: torch.Tensor,
    ends: torch.Tensor,
    *,
    check: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Follow predecessors back from ``ends`` to the sources.

    Args:
        graph: the searched graph.
        pred: (R, V) from :func:`shortest_paths`.
        rows: (Q,) int64 row of each path.
        ends: (Q,) int64 last vertex of each path (-1: an empty path).
        check: validate the arguments (InputError naming the bad one); False skips that.

    Returns:
        vertices (Q, H) int64 from source to end, padded with -1 after ``lengths``;
        entries (Q, H - 1) int64 the graph entry of each hop, padded with -1;
        lengths (Q,) int64 number of vertices.
    """
    if check:
        name = "extract_paths"
        check_graph(graph, f"{name}(graph)")
        check_tensor(pred, f"{name}(pred)", shape=("R", graph.num_vertices), dtype=torch.int64)
        check_tensor(rows, f"{name}(rows)", shape=("Q",), dtype=torch.int64)
        check_tensor(ends, f"{name}(ends)", shape=(rows.shape[0],), dtype=torch.int64)
        _same_device(graph.weight.device, name, pred=pred, rows=rows, ends=ends)
        _in_range(pred, f"{name}(pred)", -1, graph.num_entries)
        _in_range(rows, f"{name}(rows)", 0, pred.shape[0])
        _in_range(ends, f"{name}(ends)", -1, graph.num_vertices)
    q = ends.shape[0]
    device = ends.device
    if q == 0:
        empty = torch.empty(0, 1, dtype=torch.int64, device=device)
        return empty, empty[:, :0], torch.empty(0, dtype=torch.int64, device=device)
    v_count = graph.num_vertices
    tails = graph.src if graph.num_entries else graph.src.new_full((1,), -1)  # gather-safe
    chain, hops = [ends], []
    cur = ends
    step = 0
    while True:
        e = torch.where(cur >= 0, pred.view(-1)[(rows * v_count + cur.clamp(min=0))], -1)
        cur = torch.where(e >= 0, tails[e.clamp(min=0)], -1)
        hops.append(e)
        chain.append(cur)
        step += 1
        if step % 16 == 0 or step > v_count:
            if not bool((cur >= 0).any()):
                break
            if step > v_count:  # a search never leaves a cycle; a given pred may hold one
                raise InputError("extract_paths(pred): a predecessor chain runs in a cycle")
    back = torch.stack(chain, 1)  # end first
    back_e = torch.stack(hops, 1)
    lengths = (back >= 0).sum(1)
    h = int(lengths.max()) if q else 0
    h = max(h, 1)
    j = torch.arange(h, device=device)[None, :]
    src_pos = (lengths[:, None] - 1 - j).clamp(min=0)
    vertices = back.gather(1, src_pos).masked_fill(j >= lengths[:, None], -1)
    je = j[:, : h - 1]
    e_pos = (lengths[:, None] - 2 - je).clamp(min=0)
    entries = back_e.gather(1, e_pos).masked_fill(je >= (lengths[:, None] - 1), -1)
    return vertices, entries, lengths
