"""Dense relaxation sweeps run in blocks without reading the device, and fixed-depth path traces.

A dense sweep relaxes every graph entry for every query row (Jacobi style: the candidates of a
sweep read the distances the sweep started from, so after ``s`` sweeps every distance is the best
over paths of at most ``s`` hops, less the pruned ones). :class:`DenseSearch` runs a block of
sweeps and hands back, as a device flag, whether the last one changed anything: a caller reads
convergence once per block instead of once per sweep. Extra sweeps after convergence change
nothing, so the result does not depend on the block sizes.

Because a vertex's predecessor settled in an earlier sweep than the vertex itself, the
predecessor chains of a converged search are at most as many hops long as the sweeps run:
:func:`trace_paths` follows them for that fixed number of steps, with no host read.
"""

from __future__ import annotations

import torch

__all__ = ["DenseSearch", "goal_costs", "start_costs", "trace_paths"]


def start_costs(sources, source_cost, v_count: int, dtype) -> torch.Tensor:
    """(R * V,) cheapest start cost of every (row, vertex), inf where none starts; sources
    (R, S) vertex ids (-1: none) with their costs (R, S)."""
    r_count = sources.shape[0]
    n = r_count * v_count
    # one spare slot at the end takes the sources that are absent: no mask to compact
    flat = torch.full((n + 1,), float("inf"), dtype=dtype, device=sources.device)
    rows = torch.arange(r_count, device=flat.device)[:, None].expand_as(sources)
    ok = (sources >= 0) & torch.isfinite(source_cost)
    at = torch.where(ok, rows * v_count + sources.clamp(min=0), n)
    cost = source_cost.to(dtype).masked_fill(~ok, float("inf"))
    flat.scatter_reduce_(0, at.reshape(-1), cost.reshape(-1), "amin")
    return flat[:n]


def goal_costs(dist, targets, target_cost, direct_cost):
    """(R, G) best target cost and which target attains it, from the (R, V) distances; (R, 0)
    without targets."""
    r, num_vertices = dist.shape
    if targets is None:
        empty = torch.empty(r, 0, dtype=dist.dtype, device=dist.device)
        return empty, torch.empty(r, 0, dtype=torch.int64, device=dist.device)
    flat = dist.reshape(-1)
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


class DenseSearch:
    """Multi-source shortest paths by dense sweeps, a block of sweeps per :meth:`sweep` call.

    Arguments as :func:`torchplan.planners.graph.shortest_paths` takes them, already checked
    (``source_cost`` and, with targets, ``target_cost`` given). No method reads the device.
    """

    def __init__(
        self,
        graph,
        sources: torch.Tensor,
        source_cost: torch.Tensor,
        *,
        targets: torch.Tensor | None = None,
        target_cost: torch.Tensor | None = None,
        direct_cost: torch.Tensor | None = None,
        vertex_group: torch.Tensor | None = None,
        heuristic: torch.Tensor | None = None,
    ) -> None:
        self.graph, self.targets = graph, targets
        self.target_cost, self.direct_cost = target_cost, direct_cost
        device, dtype = graph.weight.device, graph.weight.dtype
        r_count, v_count = sources.shape[0], graph.indptr.shape[0] - 1
        self.r_count, self.v_count = r_count, v_count
        n = r_count * v_count
        self.dist = start_costs(sources, source_cost, v_count, dtype).view(r_count, v_count)
        # predecessors carry one spare slot at the end: the entries that win nothing write there
        self.pred_slots = torch.full((n + 1,), -1, dtype=torch.int64, device=device)
        self.pred = self.pred_slots[:n].view(r_count, v_count)
        self.group = (
            vertex_group
            if vertex_group is not None
            else torch.zeros(v_count, dtype=torch.int64, device=device)
        )
        self.h = heuristic.to(dtype) if (heuristic is not None and targets is not None) else None
        src, dst = graph.src, graph.dst
        self.entry = torch.arange(src.shape[0], device=device)[None, :].expand(r_count, -1)
        self.flat_target = torch.arange(r_count, device=device)[:, None] * v_count + dst[None, :]
        self.sweeps = 0
        self._goals()

    def _goals(self) -> None:
        self.goal_best, self.goal_slot = goal_costs(
            self.dist, self.targets, self.target_cost, self.direct_cost
        )

    def sweep(self, count: int) -> torch.Tensor:
        """Run ``count`` sweeps; returns a 0-d bool tensor: the last one improved a distance."""
        src, dst, w = self.graph.src, self.graph.dst, self.graph.weight
        dist, r_count = self.dist, self.r_count
        spare = self.pred_slots.shape[0] - 1
        changed = torch.zeros((), dtype=torch.bool, device=dist.device)
        for _ in range(count):
            du = dist[:, src]
            cand = du + w
            if self.targets is not None:
                f = du if self.h is None else du + self.h[:, src]
                bound = self.goal_best.gather(1, self.group[src][None, :].expand(r_count, -1))
                cand = cand.masked_fill(f >= bound, float("inf"))
            old = dist[:, dst]
            dist.scatter_reduce_(1, dst[None, :].expand(r_count, -1), cand, "amin")
            win = (cand == dist[:, dst]) & (cand < old)
            changed = win.any()
            sink = torch.where(win, self.flat_target, spare).reshape(-1)
            self.pred_slots.scatter_reduce_(
                0, sink, self.entry.reshape(-1), "amin", include_self=False
            )
            if self.targets is not None:
                self._goals()
        self.sweeps += count
        return changed


def trace_paths(
    graph, pred: torch.Tensor, rows: torch.Tensor, ends: torch.Tensor, steps: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Follow predecessors back from ``ends`` (Q,) for ``steps`` hops, with no host read.

    Returns vertices (Q, steps + 1) from source to end padded with -1, entries (Q, steps) the
    graph entry of each hop padded with -1, lengths (Q,) vertices, and a 0-d bool tensor: some
    chain is longer than ``steps`` (then the paths are cut short; see the module docstring).
    """
    v_count = graph.indptr.shape[0] - 1
    tails = graph.src if graph.dst.shape[0] else graph.src.new_full((1,), -1)  # gather-safe
    chain, hops = [ends], []
    cur = ends
    for _ in range(steps):
        e = torch.where(cur >= 0, pred.view(-1)[rows * v_count + cur.clamp(min=0)], -1)
        cur = torch.where(e >= 0, tails[e.clamp(min=0)], -1)
        hops.append(e)
        chain.append(cur)
    if not hops:
        hops.append(torch.full_like(ends, -1))
    back = torch.stack(chain, 1)  # end first
    back_e = torch.stack(hops, 1)
    lengths = (back >= 0).sum(1)
    h = steps + 1
    j = torch.arange(h, device=ends.device)[None, :]
    src_pos = (lengths[:, None] - 1 - j).clamp(min=0)
    vertices = back.gather(1, src_pos).masked_fill(j >= lengths[:, None], -1)
    je = j[:, :steps]
    e_pos = (lengths[:, None] - 2 - je).clamp(min=0)
    entries = (
        back_e[:, : max(steps, 1)].gather(1, e_pos).masked_fill(je >= (lengths[:, None] - 1), -1)
    )
    at = rows * v_count + cur.clamp(min=0)
    unfinished = (cur >= 0) & (pred.view(-1)[at] >= 0)
    return vertices, entries, lengths, unfinished.any()
