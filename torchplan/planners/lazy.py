"""Answering queries on the roadmaps: links to the roadmap, lazy PRM's search-and-check loop.

Q = P x B queries (B per problem) are answered together. Each start and goal links to k
milestones valid in its problem. Lazy PRM (Bohlin & Kavraki) then repeats: search the roadmap
for every open query, check the unknown pieces of the paths found (and screen the unknown edges
around them), block what failed, and repair the search where it used blocked edges; a path made
of known-valid pieces only solves its query. Non-lazy roadmaps check their edges when they are
made, so the first search answers. With dense searches a round runs in
:func:`torchplan.planners.lazy_search.dense_round` instead, with a fixed number of host reads
per iteration. Internal to the PRM planners.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import torch

from torchplan.planners.graph import (
    extract_paths,
    out_entries,
)
from torchplan.planners.lazy_search import RoundSearch, dense_round
from torchplan.planners.local import BudgetExceeded, check_motion_groups, check_motions
from torchplan.planners.prm_config import PhaseTimer, PlanStatus
from torchplan.planners.roadmap import INVALID, SCREENED, UNKNOWN, VALID, Roadmaps, TreeNodes

__all__ = ["FoundPaths", "PathChecks", "Queries", "SolvedPaths"]


class SolvedPaths(NamedTuple):
    """Waypoints of solved queries: ``path`` (F, L, dof) padded by the goal, ``length`` (F,),
    for the queries ``(problem[i], query[i])``."""

    problem: torch.Tensor
    query: torch.Tensor
    path: torch.Tensor
    length: torch.Tensor


class FoundPaths(NamedTuple):
    """Paths one lazy search found, for the open queries ``(problem[i], query[i])`` (F,).

    ``via_graph`` (F,): the path runs start link, roadmap edges, goal link (else the direct
    motion); ``start_slot`` / ``goal_slot`` (F,): which start and goal link it takes;
    ``verts`` (F, H) graph vertices padded with -1 after ``num_verts`` (F,); ``edge_ids``
    (F, H - 1) roadmap edges, -1 padded; ``around``: unknown edges next to the paths, to screen.
    """

    problem: torch.Tensor
    query: torch.Tensor
    via_graph: torch.Tensor
    start_slot: torch.Tensor
    goal_slot: torch.Tensor
    verts: torch.Tensor
    num_verts: torch.Tensor
    edge_ids: torch.Tensor
    around: torch.Tensor | None


class PathChecks(NamedTuple):
    """What checking found paths changed in the graph: the entries now ``blocked`` and those
    ``raised`` (dearer: a learnt witness lies near); None where there are none."""

    blocked: torch.Tensor | None
    raised: torch.Tensor | None


class Queries:
    """The state of Q = P x B queries while they are answered: connections, status, paths."""

    def __init__(self, maps: Roadmaps, starts: torch.Tensor, goals: torch.Tensor):
        # starts, goals: (P, B, dof), normalised
        self.maps = maps
        self.starts, self.goals = starts, goals
        p_count, b_count, _ = starts.shape
        device = starts.device
        self.p_count, self.b_count = p_count, b_count
        self.status = torch.full((p_count, b_count), -1, dtype=torch.int64, device=device)
        self.solved_paths: list[SolvedPaths] = []
        self.direct_cost = maps.space.distance(starts, goals)
        self.direct_state = torch.zeros(p_count, b_count, dtype=torch.int8, device=device)
        self.lazy_iterations = 0
        self.conn: torch.Tensor | None = None  # (P, 2B, k) milestone links, set by connect

    def open(self) -> torch.Tensor:
        return self.status < 0

    def focus(self) -> torch.Tensor:
        """(F, dof) starts and goals of the open queries."""
        open_ = self.open()
        return torch.cat([self.starts[open_], self.goals[open_]])

    def trees(self) -> TreeNodes | None:
        """The configurations likely connected to each row of :meth:`focus` (``tree``: the
        row): the row itself first, then the milestones of the components (of edges known
        valid or passed by the coarse screen) that its links not known blocked reach. None
        before the first connection."""
        maps = self.maps
        focus = self.focus()
        f_count, u_count = focus.shape[0], maps.num_milestones
        if f_count == 0 or u_count == 0 or self.conn is None:
            return None
        device = focus.device
        pp, bb = self.open().nonzero(as_tuple=True)
        rp, rs = torch.cat([pp, pp]), torch.cat([bb, self.b_count + bb])
        links, ok = self.conn[rp, rs], self.conn_state[rp, rs] != INVALID  # (F, k)
        label = maps.components(screened=True)
        root = label[rp[:, None] * u_count + links.clamp(min=0)]
        owner = torch.full_like(label, -1)
        row = torch.arange(f_count, device=device)[:, None].expand_as(root)
        owner[root[ok]] = row[ok]
        tree = owner[label]
        w = (tree >= 0).nonzero().squeeze(1)
        nodes = torch.cat([focus, maps.milestones[w % u_count]])
        return TreeNodes(nodes, torch.cat([torch.arange(f_count, device=device), tree[w]]))

    def connect(self, timer: PhaseTimer) -> None:
        """Link every start and goal to k milestones valid in its problem (kNN on the roadmap)."""
        maps, cfg = self.maps, self.maps.config
        p_count, b_count = self.p_count, self.b_count
        k, kc = cfg.k, maps.candidate_k()
        space = maps.space
        with timer("knn"):
            qs = torch.cat([self.starts, self.goals], 1).reshape(-1, space.dof)
            idx = maps.neighbours.query(space.embed(qs), kc)  # (P * 2B, kc)
            idx = idx.reshape(p_count, 2 * b_count, kc)
            if kc > k or not bool(maps.member.all()):  # keep the first k valid in the problem
                ok = (idx >= 0) & maps.member.gather(
                    1, idx.clamp(min=0).reshape(p_count, -1)
                ).reshape(idx.shape)
                ok &= torch.cumsum(ok, -1) <= k
                rank = torch.where(ok, torch.cumsum(ok, -1) - 1, k)  # kept ones first, in order
                slot = torch.full(
                    (p_count, 2 * b_count, k + 1), -1, dtype=torch.int64, device=idx.device
                )
                slot.scatter_(2, rank, torch.where(ok, idx, -1))
                idx = slot[..., :k]
            elif idx.shape[-1] < k:
                pad = torch.full(
                    (*idx.shape[:-1], k - idx.shape[-1]), -1, dtype=torch.int64, device=idx.device
                )
                idx = torch.cat([idx, pad], -1)
        q_all = torch.cat([self.starts, self.goals], 1)
        if maps.num_milestones > 0:
            cost = space.distance(q_all[:, :, None, :], maps.milestones[idx.clamp(min=0)])
            cost = cost.masked_fill(idx < 0, float("inf"))
        else:
            cost = torch.full(idx.shape, float("inf"), dtype=space.dtype, device=idx.device)
        self.conn = idx  # (P, 2B, k) milestone index, -1 none
        self.conn_cost = cost
        self.conn_state = torch.zeros(idx.shape, dtype=torch.int8, device=idx.device)
        self.conn_state[idx < 0] = INVALID

    def screen_connections(self, timer: PhaseTimer, deadline, coarse: float = 8.0) -> None:
        """Lazy: look at every start/goal link at ``coarse`` x the resolution, drop the blocked.

        A configuration found invalid blocks its link at any resolution, so this only removes
        links that are certainly blocked, at an eighth of the cost of checking them; the links
        that pass stay unknown until a path uses them. It saves the lazy loop from discovering
        a cluttered start's blocked links one search at a time.
        """
        maps = self.maps
        need = (self.conn_state == UNKNOWN) & self.open().repeat(1, 2)[..., None]
        pp, qq, jj = need.nonzero(as_tuple=True)
        if pp.numel() == 0:
            return
        q_all = torch.cat([self.starts, self.goals], 1)
        with timer("local_planning"):
            ok = check_motions(
                maps.space,
                maps.validity,
                q_all[pp, qq],
                maps.milestones[self.conn[pp, qq, jj]],
                coarse * maps.resolution,
                problem=pp if maps.validity.stacked else None,
                batch_size=maps.config.batch_size,
                deadline=deadline,
                stats=maps.stats,
                check=False,
            )
        self.conn_state[pp[~ok], qq[~ok], jj[~ok]] = INVALID

    def check_connections(self, timer: PhaseTimer, deadline) -> None:
        """Non-lazy: check every start/goal connection and the direct motions of open queries."""
        maps, space = self.maps, self.maps.space
        open_ = self.open()
        need = (self.conn_state == UNKNOWN) & open_.repeat(1, 2)[..., None]
        pp, qq, jj = need.nonzero(as_tuple=True)
        q_all = torch.cat([self.starts, self.goals], 1)
        dp, db = ((self.direct_state == UNKNOWN) & open_).nonzero(as_tuple=True)
        q0 = torch.cat([q_all[pp, qq], self.starts[dp, db]])
        q1 = torch.cat([maps.milestones[self.conn[pp, qq, jj]], self.goals[dp, db]])
        problem = torch.cat([pp, dp])
        with timer("local_planning"):
            ok = check_motions(
                space,
                maps.validity,
                q0,
                q1,
                maps.resolution,
                problem=problem if maps.validity.stacked else None,
                batch_size=maps.config.batch_size,
                deadline=deadline,
                stats=maps.stats,
                certify=maps.certify,
                check=False,
            )
        n = pp.shape[0]
        self.conn_state[pp, qq, jj] = torch.where(ok[:n], VALID, INVALID).to(torch.int8)
        self.direct_state[dp, db] = torch.where(ok[n:], VALID, INVALID).to(torch.int8)

    def search_round(self, timer: PhaseTimer, deadline, cap: int | None = None) -> torch.Tensor:
        """Lazy iterations on the current roadmap until every open query is solved or cut off,
        or ``cap`` iterations have run.

        Returns the (P, B) mask of open queries that have no path on this roadmap.
        """
        run = RoundSearch(self, timer)
        if (
            run.mode == "dense" and run.v_count > 0 and not self.maps.config.learn_witnesses
        ):  # a fixed number of host reads per iteration (and the certifier's own)
            dense_round(self, run, timer, deadline, cap)
            return run.cut_off & self.open()
        iterations = 0
        while True:
            active = self.open() & ~run.cut_off  # (P, B)
            if not bool(active.any()):
                break
            if cap is not None and iterations >= cap:
                break  # grow the roadmap before searching on
            iterations += 1
            if deadline is not None and time.perf_counter() > deadline:
                raise BudgetExceeded
            self.lazy_iterations += 1
            with timer("search"):
                found = self._find_paths(run, active)
            if found is None:
                continue
            with timer("local_planning"):
                checks = self._check_path(found, deadline)
                near = self._check_around(found.around, deadline)
                blocked = checks.blocked
                if near is not None:
                    blocked = near if blocked is None else torch.cat([blocked, near])
                run.blocked, run.raised = blocked, checks.raised
            self._record_checked(found)
        return run.cut_off & self.open()

    def _find_paths(self, run: RoundSearch, active: torch.Tensor) -> FoundPaths | None:
        """Search for the ``active`` (P, B) queries; those without a path are cut off."""
        ends = run.ends(active)
        res = run.shortest(ends)
        if res is not None:
            goal_cost, goal_slot = res.goal_cost.T, res.goal_slot.T  # (P, B)
        else:
            goal_cost = ends.direct
            goal_slot = torch.full_like(active, -1, dtype=torch.int64)
        found = active & torch.isfinite(goal_cost)
        run.cut_off |= active & ~found
        fp, fb = found.nonzero(as_tuple=True)
        if fp.numel() == 0:
            return None
        slot = goal_slot[fp, fb]
        via_graph = slot >= 0
        end = torch.where(via_graph, ends.targets[fb, fp, slot.clamp(min=0)], -1)
        if res is not None:
            verts, entries, nv = extract_paths(self.maps.graph, res.pred, fb, end, check=False)
            edge_ids = torch.where(entries >= 0, self.maps.graph.edge_id[entries.clamp(min=0)], -1)
        else:
            verts = torch.full((fp.numel(), 1), -1, dtype=torch.int64, device=fp.device)
            edge_ids = verts[:, :0]
            nv = torch.zeros(fp.numel(), dtype=torch.int64, device=fp.device)
        root = verts[:, 0]
        # which start link leads to the root vertex, and which goal link leaves the end
        s_slot = (run.vertex[fp, fb] == root[:, None]).to(torch.int64).argmax(-1)
        around = self._around(verts, edge_ids) if res is not None else None
        return FoundPaths(fp, fb, via_graph, s_slot, slot.clamp(min=0), verts, nv, edge_ids, around)

    def _record_checked(self, found: FoundPaths) -> None:
        """Record the found paths whose every piece is now known valid (and certified)."""
        maps, b_count = self.maps, self.b_count
        fp, fb, via_graph, s_slot, g_slot, verts, nv, edge_ids, _ = found
        g_ok = torch.where(
            via_graph,
            self.conn_state[fp, fb, s_slot] == VALID,
            self.direct_state[fp, fb] == VALID,
        )
        g_ok &= torch.where(via_graph, self.conn_state[fp, b_count + fb, g_slot] == VALID, True)
        e_ids = edge_ids.clamp(min=0)
        e_ok = (maps.state[e_ids] == VALID) & ~maps.unproven(e_ids)
        g_ok &= (e_ok | (edge_ids < 0)).all(1)
        sel = g_ok.nonzero().squeeze(1)
        if sel.numel() > 0:
            self._record(fp[sel], fb[sel], via_graph[sel], verts[sel], nv[sel])

    def _around(self, verts: torch.Tensor, edge_ids: torch.Tensor) -> torch.Tensor | None:
        """Unknown roadmap edges leaving the vertices of found paths (F, W), not on a path;
        at most ``config.lazy_neighbourhood``, those nearest the path starts first."""
        maps = self.maps
        budget = maps.config.lazy_neighbourhood
        if budget <= 0 or verts.numel() == 0:
            return None
        graph = maps.graph
        # path order: column by column, so every path gets its first vertices' edges
        v = verts.T.reshape(-1)
        at = v.clamp(min=0)
        degree = torch.where(v >= 0, graph.indptr[at + 1] - graph.indptr[at], 0)  # pads: none
        _, entry = out_entries(graph, at, degree)
        if entry.numel() == 0:
            return None
        eid = graph.edge_id[entry]
        keep = (maps.state[eid] == UNKNOWN) & ((maps.proven[eid] & SCREENED) == 0)
        keep &= torch.isfinite(graph.weight[entry])
        keep &= ~torch.isin(eid, edge_ids.reshape(-1))  # not on a path (pads are -1: no match)
        eid = eid[keep]
        # first occurrence of each edge, in path order
        uniq, inverse = torch.unique(eid, return_inverse=True)
        first = torch.full_like(uniq, eid.numel()).scatter_reduce_(
            0, inverse, torch.arange(eid.numel(), device=eid.device), "amin"
        )
        return uniq[torch.argsort(first)][:budget]

    def _check_around(
        self, extra: torch.Tensor | None, deadline, coarse: float = 8.0
    ) -> torch.Tensor | None:
        """Screen the roadmap edges ``extra`` at ``coarse`` x the resolution: the blocked ones
        are blocked at any resolution; the others stay unknown (checked in full when a path
        uses them) and are not screened again. Returns the graph entries now blocked."""
        maps = self.maps
        if extra is None or extra.numel() == 0:
            return None
        ok = maps.check_edges(extra, coarse * maps.resolution, deadline)
        maps.proven[extra] |= torch.where(ok, SCREENED, 0).to(maps.proven.dtype)  # unique
        bad = extra[~ok]
        return maps.set_edge_states(bad, torch.zeros_like(bad, dtype=torch.bool))

    def _check_path(self, found: FoundPaths, deadline) -> PathChecks:
        """Check the unknown pieces of the found paths; returns the graph entries now blocked
        and those made dearer by the collisions found."""
        fp, fb, via_graph, s_slot, g_slot = found[:5]
        edge_ids = found.edge_ids
        maps, b_count = self.maps, self.b_count
        stacked = maps.validity.stacked
        # start link, goal link (graph paths) or the direct motion, and the roadmap edges
        s_need = via_graph & (self.conn_state[fp, fb, s_slot] == UNKNOWN)
        g_need = via_graph & (self.conn_state[fp, b_count + fb, g_slot] == UNKNOWN)
        d_need = ~via_graph & (self.direct_state[fp, fb] == UNKNOWN)
        # roadmap edges to check, each in the group of the first path that uses it
        owner = torch.arange(edge_ids.shape[0], device=edge_ids.device)[:, None].expand_as(edge_ids)
        used = edge_ids >= 0
        e_all, e_owner = edge_ids[used], owner[used]
        e_uniq, inverse = torch.unique(e_all, return_inverse=True)
        e_group = torch.full_like(e_uniq, edge_ids.shape[0])
        e_group.scatter_reduce_(0, inverse, e_owner, "amin")
        need = (maps.state[e_uniq] == UNKNOWN) | maps.unproven(e_uniq)
        e_need, e_group = e_uniq[need], e_group[need]
        si, gi, di = (
            s_need.nonzero().squeeze(1),
            g_need.nonzero().squeeze(1),
            d_need.nonzero().squeeze(1),
        )
        m = maps.milestones
        q0 = torch.cat(
            [
                self.starts[fp[si], fb[si]],
                m[self.conn[fp[gi], b_count + fb[gi], g_slot[gi]]],
                self.starts[fp[di], fb[di]],
                m[maps.eu[e_need]],
            ]
        )
        q1 = torch.cat(
            [
                m[self.conn[fp[si], fb[si], s_slot[si]]],
                self.goals[fp[gi], fb[gi]],
                self.goals[fp[di], fb[di]],
                m[maps.ev[e_need]],
            ]
        )
        problem = torch.cat([fp[si], fp[gi], fp[di], maps.ep[e_need]]) if stacked else None
        if q0.shape[0] == 0:
            return PathChecks(None, None)
        # a path is given up at its first blocked motion: the rest stays unknown
        group = torch.cat([si, gi, di, e_group])
        if maps.config.learn_witnesses:
            maps.stats["blocked_states"] = []
        ok, decided = check_motion_groups(
            maps.space,
            maps.validity,
            q0,
            q1,
            maps.resolution,
            group,
            problem=problem,
            batch_size=maps.config.batch_size,
            deadline=deadline,
            stats=maps.stats,
            certify=maps.certify,
            check=False,
        )
        state = torch.where(ok, VALID, INVALID).to(torch.int8)
        state = torch.where(decided, state, torch.full_like(state, UNKNOWN))
        ns, ng, nd = si.numel(), gi.numel(), di.numel()
        self.conn_state[fp[si], fb[si], s_slot[si]] = state[:ns]
        self.conn_state[fp[gi], b_count + fb[gi], g_slot[gi]] = state[ns : ns + ng]
        self.direct_state[fp[di], fb[di]] = state[ns + ng : ns + ng + nd]
        rest = slice(ns + ng + nd, None)
        blocked = maps.set_edge_states(
            e_need[decided[rest]], ok[rest][decided[rest]], proven=maps.certify is not None
        )
        found = maps.stats.pop("blocked_states", None)
        raised = maps.add_witnesses(torch.cat(found)) if found else None
        return PathChecks(blocked, raised)

    def _record(self, fp, fb, via_graph, verts, nv) -> None:
        """Store the waypoints of solved queries: start, milestones..., goal."""
        path, length = self.waypoints(fp, fb, via_graph, verts, nv)
        self.status[fp, fb] = PlanStatus.SOLVED
        self.add_solved(fp, fb, path, length)

    def waypoints(self, fp, fb, via_graph, verts, nv, width: int | None = None):
        """(F, L, dof) start, milestones of ``verts``, goal, padded by the goal, and (F,)
        lengths, of the queries (fp, fb). ``width``: L if known (else a host read sizes it)."""
        m, u_count = self.maps.milestones, self.maps.num_milestones
        nv = torch.where(via_graph, nv, 0)
        length = nv + 2
        if width is None:
            width = int(length.max())
        j = torch.arange(width, device=m.device)[None, :]
        mid = verts.clamp(min=0)
        mid = mid % max(u_count, 1)
        states_mid = (
            m[mid] if u_count > 0 else self.starts[fp, fb][:, None, :].expand(-1, mid.shape[1], -1)
        )
        path = self.goals[fp, fb][:, None, :].expand(-1, width, -1).clone()
        path[:, 0] = self.starts[fp, fb]
        take = (j >= 1) & (j <= nv[:, None])
        src = (j - 1).clamp(min=0, max=mid.shape[1] - 1).expand(fp.shape[0], -1)
        gathered = states_mid.gather(1, src[..., None].expand(-1, -1, m.shape[1]))
        return torch.where(take[..., None], gathered, path), length

    def mark_solved(self, solved: torch.Tensor) -> None:
        """Mark the (P, B) ``solved`` queries solved (no host read)."""
        self.status.copy_(torch.where(solved, int(PlanStatus.SOLVED), self.status))

    def add_solved(self, fp, fb, path, length) -> None:
        """Keep the paths (F, L, dof) of the solved queries (fp, fb), padded by the goal."""
        self.solved_paths.append(SolvedPaths(fp, fb, path, length))

    def finish(self, failure: PlanStatus) -> None:
        self.status[self.open()] = int(failure)
