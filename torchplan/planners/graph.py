"""Roadmap graphs in CSR form and batched shortest paths on the device.

:class:`Graph` holds a directed graph as CSR tensors (every undirected roadmap edge appears once
per direction). :func:`shortest_paths` answers R rows of queries at once: each row is a set of
sources with start costs (a multi-source search), and optionally sets of targets to reach, one set
per *group* of vertices (with several problems stacked block-diagonally, group = problem). It
relaxes edges with ``scatter_reduce(amin)`` in sweeps until no distance changes (Bellman-Ford):

- ``"frontier"`` sweeps relax only the out-edges of vertices whose distance changed in the last
  sweep (work proportional to what changes, best on CPU);
- ``"dense"`` sweeps relax every edge of every row (no compaction, one host sync per sweep, best
  on a GPU).

With targets, a vertex whose ``dist + heuristic`` cannot beat the best target cost found so far is
not expanded (A*-style pruning; with an admissible, consistent heuristic such as the metric
distance to the goal the costs stay exact). ``delta`` turns the frontier sweeps into
delta-stepping: only dirty vertices within ``delta`` of the row's smallest tentative ``f`` are
expanded, which trades more sweeps for fewer re-expansions.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import torch

from torchplan.errors import InputError, check_tensor, describe

__all__ = ["Graph", "SearchResult", "extract_paths", "graph_from_edges", "shortest_paths"]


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
) -> Graph:
    """Build a CSR graph from an edge list.

    Args:
        num_vertices: V.
        u, v: (E,) int64 endpoints in [0, V).
        weight: (E,) positive lengths.
        symmetric: add every edge in both directions (an undirected roadmap); then entry
            ``edge_id`` is the index into ``u, v`` the entry came from.

    Returns:
        Graph with entries sorted by tail (and by head within a tail).
    """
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


def _goal_costs(flat, targets, target_cost, direct_cost, num_vertices):
    """(R, G) best target cost and which target attains it, from the flat (R*V,) distances."""
    r = targets.shape[0]
    rows = torch.arange(r, device=flat.device)[:, None, None]
    safe = targets.clamp(min=0)
    cost = flat[rows * num_vertices + safe] + target_cost
    cost = cost.masked_fill(targets < 0, float("inf"))
    best, slot = cost.min(dim=-1)
    if direct_cost is not None:
        use_direct = direct_cost <= best
        best = torch.where(use_direct, direct_cost, best)
        slot = slot.masked_fill(use_direct, -1)
    slot = slot.masked_fill(torch.isinf(best), -1)
    return best, slot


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

    Returns:
        SearchResult.
    """
    check_tensor(sources, "shortest_paths(sources)", shape=("R", "S"), dtype=torch.int64)
    r_count = sources.shape[0]
    v_count = graph.num_vertices
    device, dtype = graph.weight.device, graph.weight.dtype
    if source_cost is None:
        source_cost = torch.zeros(sources.shape, dtype=dtype, device=device)
    if source_cost.shape != sources.shape:
        raise InputError(
            f"shortest_paths(source_cost): expected shape {tuple(sources.shape)} like sources, "
            f"got {describe(source_cost)}"
        )
    if targets is not None:
        check_tensor(
            targets, "shortest_paths(targets)", shape=(r_count, "G", "T"), dtype=torch.int64
        )
        if target_cost is None:
            target_cost = torch.zeros(targets.shape, dtype=dtype, device=device)
    if mode == "auto":
        mode = "dense" if device.type == "cuda" else "frontier"
    if mode not in ("frontier", "dense"):
        raise InputError(
            f"shortest_paths(mode): expected 'auto', 'frontier' or 'dense', got {mode!r}"
        )
    inf = float("inf")

    dist = torch.full((r_count, v_count), inf, dtype=dtype, device=device)
    pred = torch.full((r_count, v_count), -1, dtype=torch.int64, device=device)
    flat, pflat = dist.view(-1), pred.view(-1)
    rows = torch.arange(r_count, device=device)[:, None].expand_as(sources)
    ok = (sources >= 0) & torch.isfinite(source_cost)
    start_flat = (rows * v_count + sources.clamp(min=0))[ok]
    flat.scatter_reduce_(0, start_flat, source_cost[ok].to(dtype), "amin")

    groups = 1 if targets is None else targets.shape[1]
    group = (
        vertex_group
        if vertex_group is not None
        else torch.zeros(v_count, dtype=torch.int64, device=device)
    )

    def goals():
        if targets is None:
            return torch.empty(r_count, 0, dtype=dtype, device=device), None
        return _goal_costs(flat, targets, target_cost, direct_cost, v_count)

    goal_best, goal_slot = goals()
    if goal_slot is None:
        goal_slot = torch.empty(r_count, 0, dtype=torch.int64, device=device)
    h_flat = (
        heuristic.reshape(-1).to(dtype) if (heuristic is not None and targets is not None) else None
    )
    sweeps = 0
    limit = max_sweeps if max_sweeps is not None else max(v_count, 1)

    if mode == "dense":
        sweeps = _dense_sweeps(graph, dist, pred, goals, group, h_flat, targets is not None, limit)
        goal_best, goal_slot = goals() if targets is not None else (goal_best, goal_slot)
        return SearchResult(dist, pred, goal_best, goal_slot, sweeps)

    dirty = torch.zeros(r_count * v_count, dtype=torch.bool, device=device)
    dirty[start_flat] = True
    degree = graph.indptr[1:] - graph.indptr[:-1]
    while sweeps < limit:
        idx = dirty.nonzero().squeeze(1)
        if idx.numel() == 0:
            break
        if targets is not None:  # prune what cannot beat the best goal of its row and group
            f = flat[idx] if h_flat is None else flat[idx] + h_flat[idx]
            row = idx // v_count
            bound = goal_best.reshape(-1)[row * groups + group[idx % v_count]]
            alive = f < bound
            dirty[idx[~alive]] = False
            idx, f, row = idx[alive], f[alive], row[alive]
            if idx.numel() == 0:
                break
        if delta is not None:
            f = flat[idx] if (targets is None or h_flat is None) else f
            row = idx // v_count
            fmin = torch.full((r_count,), inf, dtype=dtype, device=device)
            fmin.scatter_reduce_(0, row, f, "amin")
            idx = idx[f <= fmin[row] + delta]
        dirty[idx] = False
        sweeps += 1
        _relax_frontier(graph, flat, pflat, dirty, idx, degree, v_count, max_pairs)
        if targets is not None:
            goal_best, goal_slot = goals()
    return SearchResult(dist, pred, goal_best, goal_slot, sweeps)


def _relax_frontier(graph, flat, pflat, dirty, idx, degree, v_count, max_pairs):
    """Relax the out-edges of the (row, vertex) pairs ``idx`` (flat indices), in chunks."""
    u = idx % v_count
    deg = degree[u]
    csum = torch.cumsum(deg, 0)
    total = int(csum[-1]) if csum.numel() else 0
    if total == 0:
        return
    # chunk boundaries in the frontier so that each chunk relaxes <= max_pairs entries
    if total <= max_pairs:
        bounds = [0, idx.numel()]
    else:
        cuts = torch.arange(max_pairs, total, max_pairs, device=idx.device)
        inner = torch.searchsorted(csum, cuts, right=True).tolist()
        bounds = sorted({0, *inner, idx.numel()})
    for a, b in itertools.pairwise(bounds):
        if b <= a:
            continue
        part, d = idx[a:b], deg[a:b]
        n = int(d.sum())
        if n == 0:
            continue
        owner = torch.repeat_interleave(torch.arange(b - a, device=idx.device), d, output_size=n)
        first = torch.cumsum(d, 0) - d
        entry = graph.indptr[u[a:b]][owner] + (torch.arange(n, device=idx.device) - first[owner])
        cand = flat[part][owner] + graph.weight[entry]
        target = (part // v_count)[owner] * v_count + graph.dst[entry]
        better = cand < flat[target]
        cand, target, entry = cand[better], target[better], entry[better]
        if cand.numel() == 0:
            continue
        flat.scatter_reduce_(0, target, cand, "amin")
        win = cand == flat[target]
        target, entry = target[win], entry[win]
        pflat.scatter_reduce_(0, target, entry, "amin", include_self=False)
        dirty[target] = True


def _dense_sweeps(graph, dist, pred, goals, group, h_flat, has_targets, limit):
    """Relax every entry for every row each sweep until nothing changes; returns the sweeps."""
    r_count, v_count = dist.shape
    src, dst, w = graph.src, graph.dst, graph.weight
    groups_goal, _ = goals()
    h = h_flat.view(r_count, v_count) if h_flat is not None else None
    sweeps = 0
    while sweeps < limit:
        sweeps += 1
        du = dist[:, src]
        cand = du + w
        if has_targets:
            f = du if h is None else du + h[:, src]
            bound = groups_goal.gather(1, group[src][None, :].expand(r_count, -1))
            cand = cand.masked_fill(f >= bound, float("inf"))
        old = dist.clone()
        dist.scatter_reduce_(1, dst[None, :].expand(r_count, -1), cand, "amin")
        win = (cand == dist[:, dst]) & (cand < old[:, dst])
        if not bool(win.any()):
            break
        entry = torch.arange(src.shape[0], device=src.device)[None, :].expand(r_count, -1)
        pflat = pred.view(-1)
        flat_target = torch.arange(r_count, device=src.device)[:, None] * v_count + dst[None, :]
        pflat.scatter_reduce_(0, flat_target[win], entry[win], "amin", include_self=False)
        if has_targets:
            groups_goal, _ = goals()
    return sweeps


def extract_paths(
    graph: Graph, pred: torch.Tensor, rows: torch.Tensor, ends: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Follow predecessors back from ``ends`` to the sources.

    Args:
        graph: the searched graph.
        pred: (R, V) from :func:`shortest_paths`.
        rows: (Q,) int64 row of each path.
        ends: (Q,) int64 last vertex of each path (-1: an empty path).

    Returns:
        vertices (Q, H) int64 from source to end, padded with -1 after ``lengths``;
        entries (Q, H - 1) int64 the graph entry of each hop, padded with -1;
        lengths (Q,) int64 number of vertices.
    """
    q = ends.shape[0]
    device = ends.device
    if q == 0:
        empty = torch.empty(0, 1, dtype=torch.int64, device=device)
        return empty, empty[:, :0], torch.empty(0, dtype=torch.int64, device=device)
    v_count = graph.num_vertices
    chain, hops = [ends], []
    cur = ends
    step = 0
    while True:
        e = torch.where(cur >= 0, pred.view(-1)[(rows * v_count + cur.clamp(min=0))], -1)
        cur = torch.where(e >= 0, graph.src[e.clamp(min=0)], -1)
        hops.append(e)
        chain.append(cur)
        step += 1
        if step % 16 == 0 or step > v_count:
            if not bool((cur >= 0).any()):
                break
            if step > v_count:  # pragma: no cover - a predecessor cycle would be a bug
                raise RuntimeError("extract_paths: predecessor chain longer than the graph")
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
