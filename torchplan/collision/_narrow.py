"""The exact narrow phase behind a checker's spheres: link meshes against the world and each other.

The conservative spheres decide first. A configuration they reject (within the joint limits) is
decided again from the link meshes, and only from the parts of them near what the spheres hit:

1. **offending spheres.** Each sphere within ``margin + delta`` of an obstacle, each self pair
   within ``margin + delta_a + delta_b`` (``delta``: the coverage of the sphere's link, see
   ``_meshmodel``). Every mesh contact lies in such a sphere's triangle list.
2. **vertices.** A vertex of an offending sphere's triangles within ``margin`` of the obstacle
   is a collision found (most rejected configurations stop here).
3. **triangles.** Each triangle of an offending sphere's list is placed in the obstacle's
   frame, skipped when its bounding sphere clears the obstacle, and tested exactly against it
   (``_obstacles.triangle_hits``).
4. **self pairs.** Overlapping inner spheres of an offending pair's links prove a collision at
   once (see ``_meshmodel``). Otherwise, for an offending pair of spheres (a, b), the triangles
   of a's list that come within ``margin + delta_b`` of sphere b, and those of b's list within
   ``margin + delta_a`` of sphere a, are tested pairwise: the two normal axes, then all
   separating axes, then (with a positive margin) the exact distance.
5. **containment.** An obstacle wholly inside a closed link mesh touches no triangle: for an
   obstacle whose centre lies in the link's bounding box, the generalised winding number of the
   link's mesh at the centre decides.

A configuration is called free only when every offending item is cleared; a sphere of a link
without a mesh, an obstacle from a distance grid (meshes or points in the world), or anything
undecided keeps the spheres' verdict. Link meshes are surfaces, so self pairs are tested for
contact, not depth (a negative margin tests them for intersection).

The spheres must be conservative (contain the link meshes) for the narrow phase to be exact:
it only ever frees configurations the spheres reject, so a sphere model that misses a contact
still misses it.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path

import torch

from torchplan._segments import segments
from torchplan.collision._meshmodel import MeshModel, mesh_model
from torchplan.collision._obstacles import Obstacles, slack_for, triangle_hits
from torchplan.collision._trigeom import (
    barycentric_point,
    closest_on_triangle,
    plane_separation,
    primitive_sdf,
    triangle_distance,
    triangle_primitive_bounds,
    triangle_separation,
)
from torchplan.errors import InputError, MeshError, UnknownLinkError, describe

__all__ = ["EXACT_MODES", "NarrowPhase", "narrow_phase", "resolve_meshes"]

logger = logging.getLogger("torchplan")

# most expanded items (triangles, vertices, triangle pairs) per batch, to bound memory
_ITEMS = 1 << 17
# most sphere-pair gaps per batch of the self stage
_PAIR_ELEMENTS = 1 << 21


def _chunks(counts: torch.Tensor, budget: int):
    """Ranges [a, b) of consecutive entries whose ``counts`` sum to about ``budget`` or less
    (one host read of the running sums)."""
    if counts.numel() == 0:
        return
    ends = torch.cumsum(counts, 0).tolist()
    a, base = 0, 0
    for b, end in enumerate(ends, start=1):
        if end - base > budget and b - 1 > a:
            yield a, b - 1
            a, base = b - 1, ends[b - 2]
    yield a, len(ends)


def _transform(rot: torch.Tensor, shift: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """``rot @ p + shift`` for rot (M, 3, 3), shift (M, 3), points (M, 3) or (M, n, 3)."""
    if points.dim() == 2:
        return (rot @ points.unsqueeze(-1)).squeeze(-1) + shift
    return points @ rot.transpose(-1, -2) + shift.unsqueeze(-2)


class NarrowPhase:
    """Exact mesh decisions behind a sphere checker (see the module docstring).

    robot: a ``torchplan.Robot`` (``link_transforms``, ``within_limits``, ``sphere_links``);
    world: the checker's world; margin: metres; pairs: (Q, 2) int64 self-collision sphere pairs;
    model: the robot's :class:`MeshModel` on the checker's device and dtype; iterations: of the
    alternating projections where those are needed.
    """

    def __init__(
        self,
        robot,
        world,
        margin: float,
        pairs: torch.Tensor,
        meshes: dict,
        *,
        spacing: float = 0.002,
        iterations: int = 24,
    ) -> None:
        self.robot, self.world, self.margin = robot, world, float(margin)
        self.meshes = meshes
        self.spacing = float(spacing)
        self.pairs = pairs.long()
        self.iterations = int(iterations)
        self.slack = slack_for(world.dtype)
        self.obstacles = Obstacles(world)
        self.field = world.has_field
        self.dtype, self.device = world.dtype, world.device
        self._model: MeshModel | None = None
        self._inner_pairs: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    @property
    def model(self) -> MeshModel:
        """The robot's :class:`MeshModel` on this device and dtype (built on first use)."""
        if self._model is None:
            cpu = mesh_model(
                list(self.robot.link_names),
                self.meshes,
                self.robot.spheres_local,
                self.robot.sphere_links,
                self.spacing,
            )
            self._model = cpu.to(self.device, self.dtype)
        return self._model

    def to(self, device, dtype) -> NarrowPhase:
        out = NarrowPhase.__new__(NarrowPhase)
        out.__dict__.update(self.__dict__)
        out.robot = self.robot.to(device=device, dtype=dtype)
        out.world = self.world.to(device=device, dtype=dtype)
        out._model = None if self._model is None else self._model.to(device, dtype)
        if self._inner_pairs is not None:
            group_of, ptr, pairs = self._inner_pairs
            out._inner_pairs = (group_of.to(device), ptr.to(device), pairs.to(device))
        out.pairs = self.pairs.to(device)
        out.obstacles = self.obstacles.to(device, dtype)
        out.slack = slack_for(dtype)
        out.dtype, out.device = dtype, torch.device(device)
        return out

    # ------------------------------------------------------------------ validity
    def refine(
        self, q: torch.Tensor, spheres: torch.Tensor, bad: torch.Tensor, widx: torch.Tensor | None
    ) -> torch.Tensor:
        """The spheres' verdict ``bad`` (N,) bool for configurations q (N, dof) with their
        spheres (N, S, 4) and worlds widx (N,) (or None), decided again from the meshes where
        the spheres reject a configuration within the joint limits. Returns (N,) bool."""
        rows = torch.nonzero(bad & self.robot.within_limits(q)).flatten()
        if rows.numel() == 0:
            return bad
        free = self.mesh_free(q[rows], spheres[rows], None if widx is None else widx[rows])
        out = bad.clone()
        out[rows[free]] = False
        return out

    def mesh_free(
        self, q: torch.Tensor, spheres: torch.Tensor, widx: torch.Tensor | None
    ) -> torch.Tensor:
        """(n,) bool: proven free by the meshes (every offending item cleared, at least one
        found), for configurations q (n, dof), their spheres (n, S, 4) and worlds (n,)."""
        n = q.shape[0]
        free = torch.ones(n, dtype=torch.bool, device=q.device)
        seen = torch.zeros(n, dtype=torch.bool, device=q.device)
        frames = self.robot.link_transforms(q)  # (n, L, 4, 4)
        triples = None
        if not self.world.is_empty:
            triples = self._world_stage(spheres, widx, frames, free, seen)
        if self.pairs.shape[0]:
            self._self_stage(spheres, frames, free, seen)
        if triples is not None and bool(self.model.link_closed.any()):
            self._containment(triples, frames, free)
        return free & seen

    # ------------------------------------------------------------------ clearance
    def clearance(
        self, q: torch.Tensor, widx: torch.Tensor | None, spheres: torch.Tensor, band: float
    ) -> torch.Tensor:
        """Mesh clearance (n,) of configurations q (n, dof) in worlds widx (n,) (or None), with
        their spheres (n, S, 4), differentiable in q through the closest points.

        The minimum over the triangles of the spheres within ``band + delta`` of an obstacle
        (or of each other) of the obstacle's signed distance at the triangle's deepest point
        (alternating projections) and of the triangle pairs' distances (0 where triangles
        intersect: surfaces have no depth); spheres of links without a mesh, or a distance
        grid, count with their own clearance. Exact where it is below ``band``; elsewhere at
        least ``band`` less the coverage, or the spheres' clearance where nothing is near.
        """
        n = q.shape[0]
        model = self.model
        frames = self.robot.link_transforms(q)  # (n, L, 4, 4), differentiable
        best = spheres.new_full((n,), math.inf)
        plain = torch.full_like(best, math.inf)  # what only the spheres can say
        sph_d = spheres.detach()
        if not self.world.is_empty:
            cfg, sph, triples = self._near_obstacles(sph_d, widx, band)
            keep = torch.ones_like(cfg, dtype=torch.bool) if self.field else ~model.has_mesh[sph]
            if bool(keep.any()):
                c, k = cfg[keep], sph[keep]
                centre = spheres[c, k, :3]
                w = None if widx is None else widx[c]
                d = self._world_distance(centre, w) - spheres[c, k, 3]
                plain = plain.scatter_reduce(0, c, d, reduce="amin")
            if triples is not None:
                best = self._world_clearance(triples, frames, best)
        if self.pairs.shape[0]:
            best, plain = self._self_clearance(sph_d, spheres, frames, best, band, plain)
        return torch.minimum(best, plain)

    def _world_clearance(self, triples, frames, best):
        """min over the triples' triangles of the obstacle's signed distance (see clearance)."""
        model = self.model
        cfg, sph, tab = triples[0], triples[1], triples[2]
        counts = model.list_count[sph]
        for a, b in _chunks(counts, _ITEMS):
            rows = torch.arange(a, b, device=cfg.device)
            with torch.no_grad():
                rot, shift, params = self._triple_frames(triples, frames.detach(), rows)
            owner, within = segments(counts[rows])
            tri = model.list_tri[model.list_ptr[sph[rows][owner]] + within]
            kinds = tab[rows][owner]
            for t, table in enumerate(self.obstacles.tables):
                sel = torch.nonzero(kinds == t).flatten()
                if sel.numel() == 0:
                    continue
                o = owner[sel]
                with torch.no_grad():
                    local = _transform(rot[o], shift[o], model.tri[tri[sel]])
                    # a distance needs convergence, not just a decision: more projections
                    _, _, weights = triangle_primitive_bounds(
                        table.kind, local, params[o], 10 * self.iterations
                    )
                # the deepest point found, placed again through the (differentiable) frames
                point = (weights.unsqueeze(-1) * model.tri[tri[sel]]).sum(-2)
                c = cfg[rows][o]
                pose = frames[c, model.sphere_links[sph[rows][o]]]
                x = _transform(pose[:, :3, :3], pose[:, :3, 3], point)
                obj, world = triples[3][rows][o], triples[4][rows][o]
                rot_o, centre = table.rot[world, obj], table.centre[world, obj]
                x_local = ((x - centre).unsqueeze(-2) @ rot_o).squeeze(-2)
                d, _ = primitive_sdf(table.kind, x_local, params[o])
                best = best.scatter_reduce(0, c, d, reduce="amin")
        return best

    def _self_clearance(self, sph_d, spheres, frames, best, band, plain):
        """(best, plain) lowered by the near triangle pairs' distances and by the sphere
        pairs of links without a mesh (see clearance)."""
        model = self.model
        first, second = self.pairs[:, 0], self.pairs[:, 1]
        reach = band + model.delta[first] + model.delta[second]
        c = sph_d[:, :, :3]
        gap = (c[:, first] - c[:, second]).norm(dim=-1) - sph_d[0, first, 3] - sph_d[0, second, 3]
        i, p = torch.nonzero(~(gap > reach), as_tuple=True)
        if i.numel() == 0:
            return best, plain
        sa, sb = first[p], second[p]
        lone = ~(model.has_mesh[sa] & model.has_mesh[sb])
        if bool(lone.any()):
            pair_gap = (spheres[i[lone], sa[lone], :3] - spheres[i[lone], sb[lone], :3]).norm(
                dim=-1
            ) - (spheres[i[lone], sa[lone], 3] + spheres[i[lone], sb[lone], 3])
            plain = plain.scatter_reduce(0, i[lone], pair_gap, reduce="amin")
        item_a, tri_a = self._near_triangles(i, sa, sb, sph_d, frames.detach(), band)
        item_b, tri_b = self._near_triangles(i, sb, sa, sph_d, frames.detach(), band)
        m = i.numel()
        na, nb = torch.bincount(item_a, minlength=m), torch.bincount(item_b, minlength=m)
        start_a, start_b = torch.cumsum(na, 0) - na, torch.cumsum(nb, 0) - nb
        counts = na * nb
        num = model.num_triangles
        for a, b in _chunks(counts, _ITEMS):
            owner, within = segments(counts[a:b])
            owner = owner + a
            ia = start_a[owner] + torch.div(within, nb[owner], rounding_mode="floor")
            ib = start_b[owner] + torch.remainder(within, nb[owner])
            key = torch.unique((i[owner] * num + tri_a[ia]) * num + tri_b[ib])
            cfg = torch.div(key, num * num, rounding_mode="floor")
            ta = torch.div(key, num, rounding_mode="floor") % num
            tb = key % num
            pa, pb = frames[cfg, model.tri_link[ta]], frames[cfg, model.tri_link[tb]]
            wa = _transform(pa[:, :3, :3], pa[:, :3, 3], model.tri[ta])
            wb = _transform(pb[:, :3, :3], pb[:, :3, 3], model.tri[tb])
            with torch.no_grad():
                crossing = ~(triangle_separation(wa, wb) > 0)
                _, ba, bb = triangle_distance(wa, wb)
            xa = (ba.unsqueeze(-1) * wa).sum(-2)
            xb = (bb.unsqueeze(-1) * wb).sum(-2)
            # a clamped square root: touching points give a finite gradient
            d = ((xa - xb) ** 2).sum(-1).clamp_min(1e-30).sqrt()
            d = torch.where(crossing, torch.zeros_like(d), d)
            best = best.scatter_reduce(0, cfg, d, reduce="amin")
        return best, plain

    def _world_distance(self, points: torch.Tensor, widx: torch.Tensor | None) -> torch.Tensor:
        if widx is None:
            return self.world.packed_distance(points.unsqueeze(0))[0]
        return self.world.indexed_distance(points, widx)

    def _world_stage(self, spheres, widx, frames, free, seen):
        """Stages 1-3 against the world's primitives; marks ``free``/``seen`` in place and
        returns the offending (config, sphere, kind table, obstacle, world) triples."""
        cfg, sph, triples = self._near_obstacles(spheres, widx, self.margin)
        seen[cfg] = True
        if self.field:  # a distance grid has no exact query here: keep the spheres' verdict
            free[cfg] = False
            return None
        free[cfg[~self.model.has_mesh[sph]]] = False
        if triples is None:
            return None
        self._vertex_stage(triples, frames, free)
        self._triangle_stage(triples, frames, free)
        return triples

    def _near_obstacles(self, spheres, widx, margin):
        """The spheres (n, S, 4) within ``margin + delta`` of the world, as (config, sphere)
        lists, and their (config, sphere, kind table, obstacle, world) triples with the
        obstacles within that reach (None when there are none, or with a distance grid)."""
        model = self.model
        n, s = spheres.shape[:2]
        flat = spheres.detach().reshape(-1, 4)
        sphere_world = None if widx is None else widx.repeat_interleave(s)
        clear = self._world_distance(flat[:, :3], sphere_world) - flat[:, 3]
        near = torch.nonzero(~(clear > margin + model.delta.repeat(n))).flatten()
        cfg, sph = near // s, near % s
        if self.field:
            return cfg, sph, None
        world = None if sphere_world is None else sphere_world[near]
        centres = flat[near, :3]
        out = []
        for t, table in enumerate(self.obstacles.tables):
            w = torch.zeros_like(cfg) if world is None else world
            # offending obstacles of each near sphere, in chunks of spheres
            k = table.rot.shape[1]
            for a in range(0, near.numel(), max(1, _ITEMS // k)):
                b = min(near.numel(), a + max(1, _ITEMS // k))
                wa = w[a:b]
                local = (centres[a:b, None, :] - table.centre[wa]).unsqueeze(-2) @ table.rot[wa]
                sdf, _ = primitive_sdf(table.kind, local.squeeze(-2), table.params[wa])
                thr = margin + model.delta[sph[a:b]] + flat[near[a:b], 3]
                hit = ~(sdf > thr[:, None]) & table.real[wa]
                i, j = torch.nonzero(hit, as_tuple=True)
                out.append((cfg[a:b][i], sph[a:b][i], torch.full_like(i, t), j, wa[i]))
        if not out:
            return cfg, sph, None
        return cfg, sph, tuple(torch.cat(x) for x in zip(*out))

    def _triple_frames(self, triples, frames, rows):
        """For triples ``rows``: the map from the sphere's link frame to the obstacle's frame
        (rot (m, 3, 3), shift (m, 3)) and the obstacle's parameters (m, 3)."""
        cfg, sph, tab, obj, world = (x[rows] for x in triples)
        link = self.model.sphere_links[sph]
        pose = frames[cfg, link]  # (m, 4, 4)
        rot_o = torch.empty(rows.numel(), 3, 3, dtype=self.dtype, device=self.device)
        centre = torch.empty(rows.numel(), 3, dtype=self.dtype, device=self.device)
        params = torch.empty_like(centre)
        for t, table in enumerate(self.obstacles.tables):
            sel = tab == t
            rot_o[sel] = table.rot[world[sel], obj[sel]]
            centre[sel] = table.centre[world[sel], obj[sel]]
            params[sel] = table.params[world[sel], obj[sel]]
        rot_t = rot_o.transpose(-1, -2)
        rot = rot_t @ pose[:, :3, :3]
        shift = (rot_t @ (pose[:, :3, 3] - centre).unsqueeze(-1)).squeeze(-1)
        return rot, shift, params

    def _live_items(self, triples, frames, free, counts):
        """Chunks of the (configuration, sphere, obstacle) triples whose configuration is still
        free: rows, their frames (rot, shift, params), and each item's (owner, within) of
        ``counts`` items per triple."""
        cfg = triples[0]
        for a, b in _chunks(counts, _ITEMS):
            rows = torch.arange(a, b, device=cfg.device)
            rows = rows[free[cfg[rows]]]
            if rows.numel() == 0:
                continue
            rot, shift, params = self._triple_frames(triples, frames, rows)
            owner, within = segments(counts[rows])
            yield rows, rot, shift, params, owner, within

    def _vertex_stage(self, triples, frames, free):
        model = self.model
        cfg, sph, tab = triples[0], triples[1], triples[2]
        counts = model.vert_count[sph]
        for rows, rot, shift, params, owner, within in self._live_items(
            triples, frames, free, counts
        ):
            verts = model.vert[model.vert_ptr[sph[rows][owner]] + within]
            local = _transform(rot[owner], shift[owner], verts)
            kinds = tab[rows][owner]
            for t, table in enumerate(self.obstacles.tables):
                sel = torch.nonzero(kinds == t).flatten()
                sdf, _ = primitive_sdf(table.kind, local[sel], params[owner[sel]])
                free[cfg[rows][owner[sel[~(sdf > self.margin)]]]] = False

    def _triangle_stage(self, triples, frames, free):
        model, reach = self.model, self.margin + self.slack
        cfg, sph, tab = triples[0], triples[1], triples[2]
        counts = model.list_count[sph]
        for rows, rot, shift, params, owner, within in self._live_items(
            triples, frames, free, counts
        ):
            tri = model.list_tri[model.list_ptr[sph[rows][owner]] + within]
            kinds = tab[rows][owner]
            centre = _transform(rot[owner], shift[owner], model.tri_centre[tri])
            for t, table in enumerate(self.obstacles.tables):
                sel = torch.nonzero(kinds == t).flatten()
                sdf, _ = primitive_sdf(table.kind, centre[sel], params[owner[sel]])
                sel = sel[~(sdf - model.tri_radius[tri[sel]] > reach)]
                if sel.numel() == 0:
                    continue
                # triangles of configurations already hit need no test
                sel = sel[free[cfg[rows][owner[sel]]]]
                o = owner[sel]
                local = _transform(rot[o], shift[o], model.tri[tri[sel]])
                hit = triangle_hits(
                    table.kind, local, params[o], self.margin, self.slack, self.iterations
                )
                free[cfg[rows][o[hit]]] = False

    @property
    def inner_pairs(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The inner-sphere pairs of the link pairs the self pairs test, grouped by link pair:
        (group of each self sphere pair (Q,), CSR ptr (G + 1,), inner pairs (P, 2)), int64."""
        if self._inner_pairs is None:
            model = self.model
            links = torch.sort(model.sphere_links[self.pairs].cpu(), dim=1).values
            groups, group_of = torch.unique(links, dim=0, return_inverse=True)
            owner = model.inner_link.cpu()
            out, ptr = [torch.zeros(0, 2, dtype=torch.long)], [0]
            for la, lb in groups.tolist():  # setup only: once per link pair
                ia = torch.nonzero(owner == la).flatten()
                ib = torch.nonzero(owner == lb).flatten()
                both = torch.cartesian_prod(ia, ib).reshape(-1, 2)
                out.append(both if la != lb else both[:0])
                ptr.append(ptr[-1] + out[-1].shape[0])
            group_of, ptr_t, pairs = (
                x.to(self.device) for x in (group_of, torch.tensor(ptr), torch.cat(out))
            )
            self._inner_pairs = (group_of, ptr_t, pairs)
        return self._inner_pairs

    def _inner_hits(self, rows, cfg, p, frames, free):
        """Configurations ``cfg`` (of the chunk ``rows``) with offending self pairs ``p``,
        whose links' inner spheres overlap: colliding."""
        model = self.model
        group_of, ptr, pairs = self.inner_pairs
        if pairs.shape[0] == 0:
            return
        num = ptr.numel() - 1
        key = torch.unique(cfg * num + group_of[p])
        c, g = torch.div(key, num, rounding_mode="floor"), key % num
        keep = free[c]
        c, g = c[keep], g[keep]
        counts = ptr[g + 1] - ptr[g]
        local = torch.zeros(free.numel(), dtype=torch.long, device=free.device)
        local[rows] = torch.arange(rows.numel(), device=free.device)
        pose = frames[rows][:, model.inner_link]  # (m, I, 4, 4)
        centre = (pose[..., :3, :3] @ model.inner[:, :3, None]).squeeze(-1) + pose[..., :3, 3]
        for a, b in _chunks(counts, _ITEMS):
            owner, within = segments(counts[a:b])
            owner = owner + a
            ij = pairs[ptr[g[owner]] + within]
            r = local[c[owner]]
            gap = (centre[r, ij[:, 0]] - centre[r, ij[:, 1]]).norm(dim=-1)
            reach = model.inner[ij[:, 0], 3] + model.inner[ij[:, 1], 3] + self.margin
            free[c[owner][gap < reach - self.slack]] = False

    def _self_stage(self, spheres, frames, free, seen):
        """Stage 4: offending self pairs of the configurations still free."""
        model, margin = self.model, self.margin
        first, second = self.pairs[:, 0], self.pairs[:, 1]
        reach = margin + model.delta[first] + model.delta[second]
        radii = spheres[0, :, 3]
        offset = radii[first] + radii[second] + reach
        alive = torch.nonzero(free).flatten()
        step = max(1, _PAIR_ELEMENTS // self.pairs.shape[0])
        for a in range(0, alive.numel(), step):
            rows = alive[a : a + step]
            c = spheres[rows, :, :3]
            gap = (c[:, first] - c[:, second]).norm(dim=-1) - offset  # (m, Q)
            i, p = torch.nonzero(~(gap > 0), as_tuple=True)
            cfg = rows[i]
            seen[cfg] = True
            sa, sb = first[p], second[p]
            free[cfg[~(model.has_mesh[sa] & model.has_mesh[sb])]] = False
            if cfg.numel() == 0:
                continue
            self._inner_hits(rows, cfg, p, frames, free)
            # the deepest pair of each configuration first: a hit there spares the others
            depth = gap[i, p]
            deepest = torch.full((free.numel(),), torch.inf, dtype=depth.dtype, device=depth.device)
            deepest.scatter_reduce_(0, cfg, depth, reduce="amin")
            lead = depth == deepest[cfg]
            self._self_pairs(cfg[lead], sa[lead], sb[lead], spheres, frames, free)
            rest = ~lead & free[cfg]
            if bool(rest.any()):
                self._self_pairs(cfg[rest], sa[rest], sb[rest], spheres, frames, free)

    def _near_triangles(self, cfg, own, other, spheres, frames, margin=None):
        """Triangles of sphere ``own``'s list within ``margin + delta`` of sphere ``other``
        (per item): (item (m,), triangle (m,)), in item order."""
        model = self.model
        margin = self.margin if margin is None else margin
        reach = margin + model.delta[other] + spheres[cfg, other, 3] + self.slack
        counts = model.list_count[own]
        # the other sphere's centre in own's link frame, once per item: triangles stay put
        pose = frames[cfg, model.sphere_links[own]]
        rel = (spheres[cfg, other, :3] - pose[:, :3, 3]).unsqueeze(-2) @ pose[:, :3, :3]
        target_all = rel.squeeze(-2)
        items, tris = [], []
        for a, b in _chunks(counts, _ITEMS):
            owner, within = segments(counts[a:b])
            owner = owner + a
            tri = model.list_tri[model.list_ptr[own[owner]] + within]
            target = target_all[owner]
            gap = (model.tri_centre[tri] - target).norm(dim=-1) - model.tri_radius[tri]
            keep = ~(gap > reach[owner])
            owner, tri, target = owner[keep], tri[keep], target[keep]
            corners = model.tri[tri]
            a_, b_, c_ = corners.unbind(-2)
            w = closest_on_triangle(target, a_, b_, c_)
            d = (barycentric_point(w, a_, b_, c_) - target).norm(dim=-1)
            keep = ~(d > reach[owner])
            items.append(owner[keep])
            tris.append(tri[keep])
        if not items:
            return cfg[:0], cfg[:0]
        return torch.cat(items), torch.cat(tris)

    def _self_pairs(self, cfg, sa, sb, spheres, frames, free):
        model, margin, slack = self.model, self.margin, self.slack
        item_a, tri_a = self._near_triangles(cfg, sa, sb, spheres, frames)
        item_b, tri_b = self._near_triangles(cfg, sb, sa, spheres, frames)
        m = cfg.numel()
        na = torch.bincount(item_a, minlength=m)
        nb = torch.bincount(item_b, minlength=m)
        start_a, start_b = torch.cumsum(na, 0) - na, torch.cumsum(nb, 0) - nb
        counts = na * nb
        for a, b in _chunks(counts, _ITEMS):
            owner, within = segments(counts[a:b])
            owner = owner + a
            ia = start_a[owner] + torch.div(within, nb[owner], rounding_mode="floor")
            ib = start_b[owner] + torch.remainder(within, nb[owner])
            ta, tb, c = tri_a[ia], tri_b[ib], cfg[owner]
            # the same triangle pair reached through several sphere pairs is tested once
            num = model.num_triangles
            key = torch.unique((c * num + ta) * num + tb)
            c = torch.div(key, num * num, rounding_mode="floor")
            ta = torch.div(key, num, rounding_mode="floor") % num
            tb = key % num
            keep = free[c]
            c, ta, tb = c[keep], ta[keep], tb[keep]
            pa = frames[c, model.tri_link[ta]]
            pb = frames[c, model.tri_link[tb]]
            # triangles whose bounding spheres are farther apart than the margin cannot meet
            ca = _transform(pa[:, :3, :3], pa[:, :3, 3], model.tri_centre[ta])
            cb = _transform(pb[:, :3, :3], pb[:, :3, 3], model.tri_centre[tb])
            gap = (ca - cb).norm(dim=-1) - model.tri_radius[ta] - model.tri_radius[tb]
            keep = ~(gap > max(margin, 0.0) + slack)
            c, ta, tb, pa, pb = c[keep], ta[keep], tb[keep], pa[keep], pb[keep]
            wa = _transform(pa[:, :3, :3], pa[:, :3, 3], model.tri[ta])
            wb = _transform(pb[:, :3, :3], pb[:, :3, 3], model.tri[tb])
            # most near pairs lie on one side of a plane: the full axes only for the others
            level = max(margin, 0.0) + slack
            keep = ~(plane_separation(wa, wb) > level)
            c, wa, wb = c[keep], wa[keep], wb[keep]
            sep = triangle_separation(wa, wb)
            if margin <= 0:
                hit = ~(sep > slack)
            else:
                hit = ~(sep > margin + slack)
                rows = torch.nonzero(hit & (sep > 0)).flatten()
                if rows.numel():
                    d, _, _ = triangle_distance(wa[rows], wb[rows])
                    hit[rows] = ~(d > margin + slack)
            free[c[hit]] = False

    def _containment(self, triples, frames, free):
        """Stage 5: obstacles wholly inside a closed link mesh."""
        model = self.model
        cfg, sph, tab, obj, world = triples
        keep = free[cfg]
        if not bool(keep.any()):
            return
        cfg, link, tab, obj, world = (
            cfg[keep],
            model.sphere_links[sph[keep]],
            tab[keep],
            obj[keep],
            world[keep],
        )
        keep = model.link_closed[link]
        cfg, link, tab, obj, world = cfg[keep], link[keep], tab[keep], obj[keep], world[keep]
        if cfg.numel() == 0:
            return
        num_links, num_tables, span = model.num_links, len(self.obstacles), int(obj.max()) + 1
        key = torch.unique(((cfg * num_links + link) * num_tables + tab) * span + obj)
        o = key % span
        rest = torch.div(key, span, rounding_mode="floor")
        t = rest % num_tables
        rest = torch.div(rest, num_tables, rounding_mode="floor")
        link = rest % num_links
        cfg = torch.div(rest, num_links, rounding_mode="floor")
        centre = torch.empty(key.numel(), 3, dtype=self.dtype, device=self.device)
        # the world of each configuration is the same for all of its triples
        wmap = torch.zeros(free.numel(), dtype=torch.long, device=self.device)
        wmap[triples[0]] = triples[4]
        w = wmap[cfg]
        for i, table in enumerate(self.obstacles.tables):
            sel = t == i
            centre[sel] = table.centre[w[sel], o[sel]]
        pose = frames[cfg, link]
        local = ((centre - pose[:, :3, 3]).unsqueeze(-2) @ pose[:, :3, :3]).squeeze(-2)
        inside_box = ((local >= model.link_lo[link]) & (local <= model.link_hi[link])).all(-1)
        cfg, link, local = cfg[inside_box], link[inside_box], local[inside_box]
        counts = model.link_ptr[link + 1] - model.link_ptr[link]
        winding = torch.zeros(cfg.numel(), dtype=self.dtype, device=self.device)
        for a, b in _chunks(counts, _ITEMS):
            owner, within = segments(counts[a:b])
            owner = owner + a
            tri = model.tri[model.link_ptr[link[owner]] + within] - local[owner].unsqueeze(-2)
            winding.index_add_(0, owner, _solid_angle(tri))
        inside = winding > 2 * math.pi  # winding number above one half
        free[cfg[inside]] = False


def _solid_angle(tri: torch.Tensor) -> torch.Tensor:
    """Signed solid angles (M,) of triangles (M, 3, 3) seen from the origin (Van Oosterom and
    Strackee)."""
    a, b, c = tri.unbind(-2)
    la, lb, lc = a.norm(dim=-1), b.norm(dim=-1), c.norm(dim=-1)
    det = (a * torch.linalg.cross(b, c)).sum(-1)
    den = la * lb * lc + (a * b).sum(-1) * lc + (a * c).sum(-1) * lb + (b * c).sum(-1) * la
    return 2 * torch.atan2(det, den)


EXACT_MODES = ("auto", "never", "always")
_MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf", ".dae")


def resolve_meshes(robot, exact: str, collision_meshes=None) -> dict | None:
    """The link meshes the narrow phase uses, or None when the spheres decide alone.

    exact: ``"never"`` (None), ``"auto"`` (the meshes when known: ``collision_meshes``, else
    the robot's own ``collision_meshes``; None when there are none or the robot lacks the
    kinematics the narrow phase needs) or ``"always"`` (as auto, but raise
    :class:`~torchplan.errors.InputError` instead of returning None). collision_meshes: a
    mapping ``{link name: trimesh.Trimesh in the link frame}`` or a folder of mesh files named
    after their links (``panda_hand.obj``), for robots that ship spheres only
    (``Robot.builtin``).
    """
    if exact not in EXACT_MODES:
        raise InputError(
            f"CollisionChecker(exact): expected one of {', '.join(EXACT_MODES)}, got {exact!r}"
        )
    if exact == "never":
        return None
    needed = ("link_transforms", "link_names", "spheres_local", "sphere_links", "within_limits")
    missing = [a for a in needed if not hasattr(robot, a)]
    if missing:
        if exact == "always":
            raise InputError(
                "CollisionChecker(exact='always'): the narrow phase needs a torchplan.Robot; "
                f"got {describe(robot)} without {', '.join(missing)}"
            )
        return None
    if collision_meshes is not None:
        meshes = _given_meshes(collision_meshes, robot.link_names)
    else:
        try:
            meshes = dict(getattr(robot, "collision_meshes", None) or {})
        except MeshError:
            if exact == "always":
                raise
            logger.info("collision meshes unreadable: the spheres decide alone")
            return None
    if not meshes:
        if exact == "always":
            raise InputError(
                "CollisionChecker(exact='always'): the robot has no collision meshes; pass "
                "collision_meshes={link: trimesh} or a folder of <link>.obj files"
            )
        return None
    return meshes


def _given_meshes(value, link_names) -> dict:
    import trimesh

    if isinstance(value, (str, os.PathLike)):
        folder = Path(value)
        if not folder.is_dir():
            raise MeshError(f"CollisionChecker(collision_meshes): {str(folder)!r} is not a folder")
        out = {}
        for path in sorted(folder.iterdir()):  # setup only: once per file
            if path.suffix.lower() in _MESH_SUFFIXES and path.stem in link_names:
                try:
                    out[path.stem] = trimesh.load(path, force="mesh")
                except Exception as exc:  # trimesh raises many kinds
                    raise MeshError(
                        f"CollisionChecker(collision_meshes): cannot read {str(path)!r}: {exc}"
                    ) from exc
        if not out:
            raise MeshError(
                f"CollisionChecker(collision_meshes): no mesh file in {str(folder)!r} is named "
                f"after a link ({', '.join(link_names[:4])}, ...)"
            )
        return out
    if not isinstance(value, Mapping):
        raise InputError(
            "CollisionChecker(collision_meshes): expected a mapping {link: trimesh.Trimesh} or "
            f"a folder, got {describe(value)}"
        )
    out = {}
    for link, mesh in value.items():
        if link not in link_names:
            raise UnknownLinkError(
                f"CollisionChecker(collision_meshes): unknown link {link!r}; links: "
                f"{', '.join(link_names)}"
            )
        if not isinstance(mesh, trimesh.Trimesh):
            raise InputError(
                f"CollisionChecker(collision_meshes[{link!r}]): expected a trimesh.Trimesh, got "
                f"{describe(mesh)}"
            )
        out[str(link)] = mesh
    return out


def narrow_phase(robot, world, margin, pairs, config, exact=None, collision_meshes=None):
    """The checker's :class:`NarrowPhase`, or None (see :func:`resolve_meshes`)."""
    mode = config.exact if exact is None else exact
    meshes = resolve_meshes(robot, mode, collision_meshes)
    if meshes is None:
        return None
    return NarrowPhase(
        robot,
        world,
        margin,
        pairs,
        meshes,
        spacing=config.exact_spacing,
        iterations=config.exact_iterations,
    )
