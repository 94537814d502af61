"""The graph search of a lazy-PRM round, and the round itself for dense searches.

:class:`RoundSearch` searches the roadmap for the open queries of a
:class:`~torchplan.planners.lazy.Queries`; frontier searches are repaired after each check.
:func:`dense_round` runs a whole round of lazy iterations with dense searches and a fixed number
of host reads per iteration: each iteration searches, traces the paths and plans their checks
(the unknown pieces and the unknown edges around them) without reading the device, then reads
one small tensor (whether the search converged, whether any query is open, how many states the
checks hold), checks every planned motion in full and records the results. Internal to the PRM
planners.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import torch

from torchplan.planners.dense_search import DenseSearch, trace_paths
from torchplan.planners.graph import GraphSearch, SearchResult, shortest_paths
from torchplan.planners.local import BudgetExceeded, check_motion_steps, motion_steps
from torchplan.planners.prm_config import PhaseTimer
from torchplan.planners.roadmap import INVALID, SCREENED, UNKNOWN, VALID

__all__ = ["Ends", "RoundSearch", "dense_round"]


class Ends(NamedTuple):
    """One search's start and goal links per query row b: ``sources`` (B, P k) vertices and
    ``source_cost``; ``targets`` (B, P, k) and ``target_cost``; ``direct`` (P, B) the direct
    motion's cost (inf when blocked or the query is not searched)."""

    sources: torch.Tensor
    source_cost: torch.Tensor
    targets: torch.Tensor
    target_cost: torch.Tensor
    direct: torch.Tensor


class RoundSearch:
    """The graph search of one :meth:`Queries.search_round`: the links of the queries and, for
    frontier searches, a search built on its first lazy iteration, then repaired after each
    check (blocked edges, dearer links), not redone."""

    def __init__(self, queries, timer: PhaseTimer):
        maps, space, cfg = queries.maps, queries.maps.space, queries.maps.config
        self.queries, self.maps = queries, maps
        p_count, u_count = queries.p_count, maps.num_milestones
        device = queries.starts.device
        self.v_count = p_count * u_count
        self.cut_off = torch.zeros(p_count, queries.b_count, dtype=torch.bool, device=device)
        self.group = torch.arange(p_count, device=device).repeat_interleave(u_count)
        self.heuristic = None
        with timer("search"):
            if queries.b_count * self.v_count <= (1 << 24) and u_count > 0:
                heuristic = space.distance(
                    maps.milestones[None, None], queries.goals[:, :, None, :]
                )
                self.heuristic = heuristic.permute(1, 0, 2).reshape(queries.b_count, self.v_count)
        vertex = torch.arange(p_count, device=device)[:, None, None] * u_count + queries.conn
        self.vertex = vertex.masked_fill(queries.conn < 0, -1)  # (P, 2B, k) vertex of each link
        self.mode = (
            cfg.search
            if cfg.search != "auto"
            else ("dense" if device.type == "cuda" else "frontier")
        )
        self.search: GraphSearch | None = None
        self.blocked: torch.Tensor | None = None  # graph entries blocked by the last checks
        self.raised: torch.Tensor | None = None  # and those made dearer

    def ends(self, active: torch.Tensor) -> Ends:
        """The links of the active queries (the others' at infinite cost), by query row."""
        q, inf = self.queries, float("inf")
        p_count, b_count, k = q.p_count, q.b_count, q.conn.shape[-1]
        c = q.conn_cost.masked_fill(q.conn_state == INVALID, inf)
        sc = c[:, :b_count].masked_fill(~active[..., None], inf)  # (P, B, k)
        tc = c[:, b_count:].masked_fill(~active[..., None], inf)
        direct = q.direct_cost.masked_fill((q.direct_state == INVALID) | ~active, inf)
        return Ends(
            sources=self.vertex[:, :b_count].permute(1, 0, 2).reshape(b_count, p_count * k),
            source_cost=sc.permute(1, 0, 2).reshape(b_count, p_count * k),
            targets=self.vertex[:, b_count:].permute(1, 0, 2),  # (B, P, k)
            target_cost=tc.permute(1, 0, 2),
            direct=direct,
        )

    def shortest(self, ends: Ends) -> SearchResult | None:
        """Shortest paths over the roadmap (None when it has no vertices)."""
        if self.v_count == 0:
            return None
        maps, cfg = self.maps, self.maps.config
        common: dict[str, Any] = {"targets": ends.targets, "target_cost": ends.target_cost}
        common |= {"direct_cost": ends.direct.T, "vertex_group": self.group}
        if self.mode == "dense":
            return shortest_paths(
                maps.graph,
                ends.sources,
                ends.source_cost,
                heuristic=self.heuristic,
                mode="dense",
                check=False,
                **common,
            )
        if self.search is None:
            delta = None
            if cfg.search_delta is not None and maps.cost.numel() > 0:
                delta = cfg.search_delta * float(maps.cost.mean())
            self.search = GraphSearch(
                maps.graph,
                ends.sources,
                ends.source_cost,
                heuristic=self.heuristic,
                delta=delta,
                check=False,
                **common,
            )
        else:  # repair the last search: blocked edges, dearer links
            self.search.update(
                self.blocked,
                raised=self.raised,
                source_cost=ends.source_cost,
                target_cost=ends.target_cost,
                direct_cost=ends.direct.T,
            )
        return self.search.run()


class _Plan(NamedTuple):
    """The checks one dense iteration plans from its search, for every query row q = p B + b:
    which rows found a path; the motions (start links, goal links, direct motions, path
    edges, edges around the paths) with their steps, which of them ``need`` a check, and the
    slots they came from."""

    found: torch.Tensor
    via_graph: torch.Tensor
    s_slot: torch.Tensor
    g_slot: torch.Tensor
    verts: torch.Tensor
    nv: torch.Tensor
    edges: torch.Tensor  # (Q H + W,) path edges then edges around, clamped ids
    edge_ids: torch.Tensor  # (Q, H) path edges, -1 padded
    q0: torch.Tensor
    q1: torch.Tensor
    problem: torch.Tensor
    steps: torch.Tensor
    inner: torch.Tensor
    checkable: torch.Tensor
    need: torch.Tensor
    certified: int  # the first ``certified`` motions go to the certifier


def dense_round(queries, run: RoundSearch, timer: PhaseTimer, deadline, cap: int | None) -> None:
    """Lazy iterations with dense searches until no query is open and not cut off, or ``cap``
    iterations have run (see the module docstring); ``run.cut_off`` marks the queries left
    without a path. A round reads the device once per iteration (more when a search needs
    more sweeps than the last one), and once at its end."""
    q, maps = queries, queries.maps
    graph, device = maps.graph, queries.starts.device
    p_count, b_count = q.p_count, q.b_count
    fp = torch.arange(p_count, device=device).repeat_interleave(b_count)  # query rows
    fb = torch.arange(b_count, device=device).repeat(p_count)
    paths = _Solved(q, fp, fb)
    try:  # a time limit keeps the paths solved so far
        block, iterations = 8, 0
        while cap is None or iterations < cap:
            active = q.open() & ~run.cut_off  # (P, B)
            with timer("search"):
                ends = run.ends(active)
                search = DenseSearch(
                    graph,
                    ends.sources,
                    ends.source_cost,
                    targets=ends.targets,
                    target_cost=ends.target_cost,
                    direct_cost=ends.direct.T,
                    vertex_group=run.group,
                    heuristic=run.heuristic,
                )
                changed = search.sweep(block)
                while True:  # the one read of an iteration, unless the search needs more sweeps
                    plan, unfinished = _plan(q, run, search, ends, active, fp, fb)
                    total = plan.inner.sum()
                    flags = torch.stack([changed | unfinished, active.any()]).to(total.dtype)
                    sizes = torch.stack([total, plan.need[: plan.certified].sum()])
                    more, any_active, total, n_cert = torch.cat([flags, sizes]).tolist()
                    if not any_active or not more:
                        break
                    changed = search.sweep(search.sweeps)  # double the sweeps
                block = search.sweeps
            if not any_active:
                break
            if deadline is not None and time.perf_counter() > deadline:
                raise BudgetExceeded
            iterations += 1
            q.lazy_iterations += 1
            run.cut_off |= active & ~plan.found.view(p_count, b_count)
            with timer("local_planning"):
                valid = check_motion_steps(
                    maps.space,
                    maps.validity,
                    plan.q0,
                    plan.q1,
                    plan.steps,
                    plan.inner,
                    total,
                    problem=plan.problem if maps.validity.stacked else None,
                    batch_size=maps.config.batch_size,
                    deadline=deadline,
                    stats=maps.stats,
                )
                ok, decided = valid & plan.checkable, torch.ones_like(valid)
                if n_cert:
                    _certify(q, plan, n_cert, ok, decided, fp.shape[0], deadline)
                _apply(q, plan, ok, plan.need & decided, fp, fb)
            paths.add(plan)
    finally:
        paths.flush()


def _plan(q, run, search, ends, active, fp, fb):
    """The found paths of a dense search and the motions to check on them (no host read);
    and a 0-d bool: some path is longer than the sweeps run (the search has not converged)."""
    maps, graph, b_count = q.maps, q.maps.graph, q.b_count
    goal_cost, goal_slot = search.goal_best.T.reshape(-1), search.goal_slot.T.reshape(-1)
    found = active.reshape(-1) & torch.isfinite(goal_cost)
    via_graph = found & (goal_slot >= 0)
    g_slot = goal_slot.clamp(min=0)
    end = torch.where(via_graph, ends.targets[fb, fp, g_slot], -1)
    verts, entries, nv, unfinished = trace_paths(graph, search.pred, fb, end, search.sweeps)
    edge_ids = torch.where(entries >= 0, graph.edge_id[entries.clamp(min=0)], -1)
    s_slot = (run.vertex[fp, fb] == verts[:, :1]).to(torch.int64).argmax(-1)
    # start link, goal link (graph paths) or the direct motion
    s_need = via_graph & (q.conn_state[fp, fb, s_slot] == UNKNOWN)
    g_need = via_graph & (q.conn_state[fp, b_count + fb, g_slot] == UNKNOWN)
    d_need = found & ~via_graph & (q.direct_state.view(-1) == UNKNOWN)
    # path edges, each checked in the first slot that holds it
    e_count = maps.state.shape[0]
    flat = edge_ids.reshape(-1)
    used = flat >= 0
    pos = torch.arange(flat.shape[0], device=flat.device)
    first = torch.full((e_count + 1,), flat.shape[0], dtype=torch.int64, device=flat.device)
    first.scatter_reduce_(0, torch.where(used, flat, e_count), pos, "amin")
    e = flat.clamp(min=0)
    e_need = used & (first[e] == pos) & ((maps.state[e] == UNKNOWN) | maps.unproven(e))
    near, near_need = _around(maps, graph, verts, used, flat)
    m, conn = maps.milestones, q.conn.clamp(min=0)
    q_s, q_g = q.starts[fp, fb], q.goals[fp, fb]
    edges = torch.cat([e, near])
    q0 = torch.cat([q_s, m[conn[fp, b_count + fb, g_slot]], q_s, m[maps.eu[edges]]])
    q1 = torch.cat([m[conn[fp, fb, s_slot]], q_g, q_g, m[maps.ev[edges]]])
    problem = torch.cat([fp, fp, fp, maps.ep[edges]])
    split = q0.shape[0] - near.shape[0]
    steps, checkable = motion_steps(maps.space, q0[:split], q1[:split], maps.resolution)
    coarse, coarse_ok = motion_steps(maps.space, q0[split:], q1[split:], 8.0 * maps.resolution)
    steps, checkable = torch.cat([steps, coarse]), torch.cat([checkable, coarse_ok])
    need = torch.cat([s_need, g_need, d_need, e_need, near_need])
    inner = torch.where(need & checkable, steps - 1, 0)
    certified = split if maps.certify is not None else 0  # path pieces certified, not stepped
    inner[:certified] = 0
    plan = _Plan(found, via_graph, s_slot, g_slot, verts, nv, edges, edge_ids, q0, q1, problem,
                 steps, inner, checkable, need, certified)  # fmt: skip
    return plan, unfinished


def _around(maps, graph, verts, used, flat):
    """Unknown, unscreened roadmap edges leaving the path vertices and not on a path: the
    first ``config.lazy_neighbourhood`` in path order (column by column, so every path gets
    its first vertices' edges; CSR order within a vertex), as (W,) edge ids and (W,) whether
    each slot holds one. Ranks every graph entry by (first path position of its tail, place
    among the tail's entries): no host read sizes the vertices' out-entries."""
    budget, e_count, a_count = (
        maps.config.lazy_neighbourhood,
        maps.state.shape[0],
        graph.num_entries,
    )
    if budget <= 0 or a_count == 0 or e_count == 0:
        none = torch.zeros(0, dtype=torch.int64, device=verts.device)
        return none, none.bool()
    device, v_count = verts.device, graph.num_vertices
    v = verts.T.reshape(-1)
    n = v.shape[0]
    pos = torch.full((v_count + 1,), n, dtype=torch.int64, device=device)
    pos.scatter_reduce_(0, torch.where(v >= 0, v, v_count), torch.arange(n, device=device), "amin")
    tail_pos = pos[graph.src]
    within = torch.arange(a_count, device=device) - graph.indptr[graph.src]
    eid = graph.edge_id
    on_path = torch.zeros(e_count + 1, dtype=torch.bool, device=device)
    on_path[torch.where(used, flat, e_count)] = True
    keep = (tail_pos < n) & ~on_path[eid] & torch.isfinite(graph.weight)
    keep &= (maps.state[eid] == UNKNOWN) & ((maps.proven[eid] & SCREENED) == 0)
    last = (n + 1) * a_count  # above every rank
    first = torch.full((e_count + 1,), last, dtype=torch.int64, device=device)
    first.scatter_reduce_(0, torch.where(keep, eid, e_count), tail_pos * a_count + within, "amin")
    first = first[:e_count]
    order = torch.argsort(first, stable=True)[:budget]
    return order, first[order] < last


def _certify(q, plan: _Plan, count: int, valid, decided, rows: int, deadline) -> None:
    """Certify the ``count`` path pieces that need it, in place into ``valid`` and ``decided``
    (a path is given up at its first blocked piece: the rest stays undecided)."""
    maps = q.maps
    sel = torch.nonzero_static(plan.need[: plan.certified], size=count).squeeze(1)
    row = torch.arange(rows, device=sel.device)
    h = plan.edge_ids.shape[1]
    row = torch.cat([row, row, row, row.repeat_interleave(h)])  # the path of each piece
    ok, done = maps.certify(
        plan.q0[sel],
        plan.q1[sel],
        problem=plan.problem[sel] if maps.validity.stacked else None,
        group=row[sel],
        num_groups=rows,
        batch_size=maps.config.batch_size,
        deadline=deadline,
        stats=maps.stats,
    )
    valid[sel], decided[sel] = ok, done


def _apply(q, plan: _Plan, ok: torch.Tensor, need: torch.Tensor, fp, fb) -> None:
    """Write the results ``ok`` of the planned motions where ``need`` (checked, decided)."""
    maps, b_count, rows = q.maps, q.b_count, fp.shape[0]
    n_path = plan.edge_ids.numel()
    n_near = plan.edges.shape[0] - n_path
    state = torch.where(ok, VALID, INVALID).to(q.conn_state.dtype)
    s_st, g_st, d_st, _ = state.split([rows, rows, rows, n_path + n_near])
    s_need, g_need, d_need, e_need = need.split([rows, rows, rows, n_path + n_near])
    at_s, at_g = (fp, fb, plan.s_slot), (fp, b_count + fb, plan.g_slot)
    q.conn_state[at_s] = torch.where(s_need, s_st, q.conn_state[at_s])
    q.conn_state[at_g] = torch.where(g_need, g_st, q.conn_state[at_g])
    direct = q.direct_state.view(-1)
    direct.copy_(torch.where(d_need, d_st, direct))
    off = torch.zeros_like(e_need)
    checked = torch.cat([e_need[:n_path], off[n_path:]])
    screened = torch.cat([off[:n_path], e_need[n_path:]])
    proven = maps.certify is not None
    maps.record_checks(plan.edges, checked, screened, ok[3 * rows :], proven=proven)


class _Solved:
    """The paths a dense round solves, kept for every query row and compacted at its end."""

    def __init__(self, q, fp, fb):
        self.q, self.fp, self.fb = q, fp, fb
        self.mask = torch.zeros(fp.shape[0], dtype=torch.bool, device=fp.device)
        self.path: torch.Tensor | None = None
        self.length = torch.zeros(fp.shape[0], dtype=torch.int64, device=fp.device)

    def add(self, plan: _Plan) -> None:
        """Record the found paths whose every piece is now known valid (and certified)."""
        q, fp, fb = self.q, self.fp, self.fb
        maps, via = q.maps, plan.via_graph
        ok = torch.where(
            via, q.conn_state[fp, fb, plan.s_slot] == VALID, q.direct_state.view(-1) == VALID
        )
        ok &= torch.where(via, q.conn_state[fp, q.b_count + fb, plan.g_slot] == VALID, True)
        e = plan.edge_ids.clamp(min=0)
        e_ok = ((maps.state[e] == VALID) & ~maps.unproven(e)) | (plan.edge_ids < 0)
        solved = plan.found & ok & e_ok.all(1)
        width = plan.verts.shape[1] + 2  # start, the vertices, goal
        path, length = q.waypoints(fp, fb, via, plan.verts, plan.nv, width)
        q.mark_solved(solved.view(q.p_count, q.b_count))
        if self.path is None:
            self.path = path
        else:
            width = max(width, self.path.shape[1])
            path, self.path = _widen(path, width), _widen(self.path, width)
            self.path = torch.where(solved[:, None, None], path, self.path)
        self.length = torch.where(solved, length, self.length)
        self.mask |= solved

    def flush(self) -> None:
        """Hand the solved paths to the queries (one host read: which rows)."""
        if self.path is None:
            return
        sel = self.mask.nonzero().squeeze(1)
        if sel.numel():
            self.q.add_solved(self.fp[sel], self.fb[sel], self.path[sel], self.length[sel])


def _widen(path: torch.Tensor, width: int) -> torch.Tensor:
    """(Q, L, dof) padded to ``width`` columns by repeating the last (the goal)."""
    if path.shape[1] == width:
        return path
    return torch.cat([path, path[:, -1:].expand(-1, width - path.shape[1], -1)], 1)
