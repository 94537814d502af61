"""Batched clearance of sphere robots among per-environment box scenes, and of discs among discs.

Every environment of a batch has its own scene, so the world is a tensor with a leading
environment axis instead of one :class:`torchplan.World`: a scene is K boxes, axis-aligned in a
scene frame turned by a yaw about the world z axis (MotionBenchMaker's tables, shelves and cages
are built that way), and unused box slots are zero-size boxes far away.

The clearance is exact and clipped at ``cap`` metres: ``min(cap, signed clearance)``. The clip is
what makes a cheap broad phase exact: each link's spheres are cut into small groups with a
bounding sphere centred on one member (rigid on the link, so its radius never changes); a group
whose bound is ``cap`` or more from a box (or from another group) cannot bring the clipped value
below ``cap``, so only the few near (group, box) and (group, group) pairs are tested sphere by
sphere. On CUDA the dense form (every sphere against every box and every self pair) is used
instead: it is as fast there and needs no data-dependent shapes (no host sync).

The reference for all of this is :class:`torchplan.CollisionChecker` on a :class:`torchplan.World`
of the same boxes; the tests compare the two.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from torchplan._segments import segments
from torchplan.collision import link_sphere_groups

__all__ = ["BoxScenes", "DiscScenes", "SphereRobotClearance", "disc_clearance"]

# Where unused box and disc slots sit (metres): zero-size, far from anything a robot reaches.
FAR = 1.0e4


class BoxScenes(NamedTuple):
    """N scenes of K boxes each.

    Attributes:
        yaw: (N,) rotation of each scene frame about the world z axis (rad); the frame's origin
            is the world origin.
        boxes: (N, K, 6) as (cx, cy, cz, hx, hy, hz): centre in the scene frame and half
            extents (metres). Unused slots have zero half extents and centres at ``FAR``.
    """

    yaw: torch.Tensor
    boxes: torch.Tensor

    def index(self, idx: torch.Tensor) -> BoxScenes:
        return BoxScenes(self.yaw[idx], self.boxes[idx])

    def assign(self, mask: torch.Tensor, other: BoxScenes) -> BoxScenes:
        """A copy with the scenes where ``mask`` (N,) is True replaced by ``other``'s rows."""
        yaw, boxes = self.yaw.clone(), self.boxes.clone()
        yaw[mask], boxes[mask] = other.yaw, other.boxes
        return BoxScenes(yaw, boxes)

    def where(self, mask: torch.Tensor, other: BoxScenes) -> BoxScenes:
        """Row i from ``other`` where ``mask[i]``, else from self (N rows each)."""
        yaw = torch.where(mask, other.yaw, self.yaw)
        return BoxScenes(yaw, torch.where(mask[:, None, None], other.boxes, self.boxes))

    def world_boxes(self) -> torch.Tensor:
        """(N, K, 10) rows (x, y, z, qx, qy, qz, qw, size_x, size_y, size_z) in the world frame,
        the packed layout of :class:`torchplan.World`'s ``cuboids``."""
        c, s = torch.cos(self.yaw)[:, None], torch.sin(self.yaw)[:, None]
        b = self.boxes
        x = c * b[..., 0] - s * b[..., 1]
        y = s * b[..., 0] + c * b[..., 1]
        half = 0.5 * self.yaw[:, None].expand_as(x)
        zero = torch.zeros_like(x)
        quat = torch.stack([zero, zero, torch.sin(half), torch.cos(half)], -1)
        return torch.cat([torch.stack([x, y, b[..., 2]], -1), quat, 2 * b[..., 3:6]], -1)


class DiscScenes(NamedTuple):
    """N planar scenes of K discs each: ``discs`` (N, K, 3) as (x, y, r); unused: r = 0, far."""

    discs: torch.Tensor

    def index(self, idx: torch.Tensor) -> DiscScenes:
        return DiscScenes(self.discs[idx])

    def assign(self, mask: torch.Tensor, other: DiscScenes) -> DiscScenes:
        discs = self.discs.clone()
        discs[mask] = other.discs
        return DiscScenes(discs)

    def where(self, mask: torch.Tensor, other: DiscScenes) -> DiscScenes:
        return DiscScenes(torch.where(mask[:, None, None], other.discs, self.discs))


def _box_sdf(px, py, pz, box) -> torch.Tensor:
    """Signed distance from points to boxes, coordinates as separate broadcastable tensors:
    px, py, pz (...) and box a sequence of six (...) tensors (centre, half extents).

    Separate coordinates keep every op on a contiguous tensor; the (..., 3) layout with its
    size-3 reductions is several times slower on the CPU.
    """
    dx = (px - box[0]).abs_().sub_(box[3])
    dy = (py - box[1]).abs_().sub_(box[4])
    dz = (pz - box[2]).abs_().sub_(box[5])
    inside = torch.maximum(torch.maximum(dx, dy), dz).clamp_max_(0)
    outside = dx.clamp_min_(0).square_().add_(dy.clamp_min_(0).square_())
    return outside.add_(dz.clamp_min_(0).square_()).sqrt_().add_(inside)


def _to_scene(spheres: torch.Tensor, yaw: torch.Tensor):
    """Sphere centres (M, S, 4) in the world into the scene frames of yaw (M,): x, y, z (M, S)."""
    c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    x, y = spheres[..., 0], spheres[..., 1]
    return c * x + s * y, c * y - s * x, spheres[..., 2].contiguous()


class SphereRobotClearance:
    """Clipped signed clearance of a sphere robot in per-environment :class:`BoxScenes`.

    robot: a :class:`torchplan.Robot` (its ``spheres``, ``spheres_local``, ``sphere_links`` and
    ``self_collision_pairs``); cap: the clip in metres (> 0); self_collision: include the
    robot's self pairs; mode: "auto" (the broad phase on the CPU, dense on CUDA), "broadphase"
    or "dense"; group_size: spheres per broad-phase group.
    """

    def __init__(
        self,
        robot,
        cap: float,
        *,
        self_collision: bool = True,
        mode: str = "auto",
        group_size: int = 6,
    ) -> None:
        if mode not in ("auto", "broadphase", "dense"):
            raise ValueError(f"mode must be 'auto', 'broadphase' or 'dense', got {mode!r}")
        self.robot = robot
        self.cap = float(cap)
        self.mode = mode
        device, dtype = robot.lower.device, robot.lower.dtype
        members, mask, anchor, reach, group_of = link_sphere_groups(
            robot.sphere_links, robot.spheres_local, group_size
        )
        self.members, self.member_mask = members.to(device), mask.to(device)
        self.anchor, self.reach = anchor.to(device), reach.to(device, dtype)
        self.radii = robot.spheres_local[:, 3].to(device, dtype)
        self.member_radii = self.radii[self.members]
        pairs = robot.self_collision_pairs.to(torch.long).cpu()
        if not self_collision:
            pairs = pairs[:0]
        self.pairs = pairs.to(device)  # (P, 2) for the dense form
        # the same pairs sorted by (group, group), for the broad phase: the pairs of group pair
        # g are sorted_pairs[pair_start[g] : pair_start[g] + pair_count[g]]
        gi, gj = group_of[pairs[:, 0]], group_of[pairs[:, 1]]
        key = torch.minimum(gi, gj) * len(anchor) + torch.maximum(gi, gj)
        uniq, inverse, counts = torch.unique(key, return_inverse=True, return_counts=True)
        order = torch.argsort(inverse, stable=True)
        self.sorted_pairs = pairs[order].to(device)
        self.sorted_reach = self.radii[self.sorted_pairs].sum(1)  # r_i + r_j
        self.pair_count = counts.to(device)
        self.pair_start = (torch.cumsum(counts, 0) - counts).to(device)
        self.group_pairs = torch.stack([uniq // len(anchor), uniq % len(anchor)], 1).to(device)

    @property
    def num_self_pairs(self) -> int:
        return int(self.pairs.shape[0])

    def _use_dense(self, device: torch.device, count: int) -> bool:
        if self.mode != "auto":
            return self.mode == "dense"
        # tiny batches: the dense form has fewer ops; CUDA: no data-dependent shapes
        return device.type == "cuda" or count <= 8

    def __call__(self, q: torch.Tensor, scenes: BoxScenes, scene_index: torch.Tensor | None):
        """q: (M, dof) validated configurations; scene_index: (M,) scene of each row, or None
        when M equals the number of scenes (row i in scene i). Returns (M,) clipped clearance."""
        spheres = self.robot.spheres(q, check=False)
        yaw, boxes = scenes.yaw, scenes.boxes
        if scene_index is not None:
            yaw, boxes = yaw[scene_index], boxes[scene_index]
        xyz = _to_scene(spheres, yaw)
        cols = boxes.permute(2, 0, 1).contiguous()  # (6, M, K)
        if self._use_dense(q.device, q.shape[0]):
            out = self._dense(xyz, cols)
        else:
            out = self._broadphase(xyz, cols)
        return out.clamp_max(self.cap)

    def _dense(self, xyz, cols: torch.Tensor) -> torch.Tensor:
        x, y, z = (c.unsqueeze(2) for c in xyz)
        box = cols.unsqueeze(2)  # (6, M, 1, K)
        world = (_box_sdf(x, y, z, box) - self.radii[:, None]).amin((1, 2))
        if self.num_self_pairs == 0:
            return world
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        gap = _norm3(*(c[:, i] - c[:, j] for c in xyz))
        return torch.minimum(world, (gap - (self.radii[i] + self.radii[j])).amin(1))

    def _broadphase(self, xyz, cols: torch.Tensor) -> torch.Tensor:
        x = xyz[0]
        m, s, k = x.shape[0], x.shape[1], cols.shape[2]
        cap = self.cap
        out = x.new_full((m,), cap)
        ax, ay, az = (c.index_select(1, self.anchor) for c in xyz)  # (M, G) group anchors
        # world: (config, group, box) triples whose bound is below the cap, then exactly
        bound = _box_sdf(ax.unsqueeze(2), ay.unsqueeze(2), az.unsqueeze(2), cols.unsqueeze(2))
        bound = bound.sub_(self.reach[:, None])
        row, grp, box = torch.nonzero(bound < cap, as_tuple=True)
        if row.numel():
            idx = self.members.index_select(0, grp)  # (C, group_size)
            flat = (row.unsqueeze(1) * s + idx).flatten()
            px, py, pz = (c.reshape(-1).index_select(0, flat).view(idx.shape) for c in xyz)
            near = cols.view(6, -1).index_select(1, row * k + box).unsqueeze(2)  # (6, C, 1)
            d = _box_sdf(px, py, pz, near).sub_(self.member_radii.index_select(0, grp))
            d = d.masked_fill_(~self.member_mask.index_select(0, grp), cap)
            out.scatter_reduce_(0, row, d.amin(1), reduce="amin")
        if self.num_self_pairs:
            g0, g1 = self.group_pairs[:, 0], self.group_pairs[:, 1]
            gap = _norm3(*(a.index_select(1, g0) - a.index_select(1, g1) for a in (ax, ay, az)))
            bound = gap.sub_(self.reach[g0] + self.reach[g1])
            # only group pairs that could undercut the world clearance found so far (<= cap)
            row, pair = torch.nonzero(bound < out.unsqueeze(1), as_tuple=True)
            if row.numel():
                # every sphere pair of the near group pairs, flat
                count = self.pair_count.index_select(0, pair)
                total = int(count.sum())
                which, within = segments(count, total)
                slot = self.pair_start.index_select(0, pair.index_select(0, which)) + within
                ij = self.sorted_pairs.index_select(0, slot)
                rows = row.index_select(0, which)
                fi, fj = rows * s + ij[:, 0], rows * s + ij[:, 1]
                diffs = [
                    c.reshape(-1).index_select(0, fi) - c.reshape(-1).index_select(0, fj)
                    for c in xyz
                ]
                d = _norm3(*diffs).sub_(self.sorted_reach.index_select(0, slot))
                out.scatter_reduce_(0, rows, d, reduce="amin")
        return out


def _norm3(dx: torch.Tensor, dy: torch.Tensor, dz: torch.Tensor) -> torch.Tensor:
    return (dx * dx).add_(dy * dy).add_(dz * dz).sqrt_()


def disc_clearance(p: torch.Tensor, radius: float, discs: torch.Tensor, cap: float) -> torch.Tensor:
    """Clipped clearance of discs of ``radius`` at p (M, 2) among discs (M, K, 3): (M,)."""
    gap = (p.unsqueeze(1) - discs[..., :2]).norm(dim=-1) - discs[..., 2] - radius
    return gap.amin(1).clamp_max(cap) if discs.shape[1] else p.new_full((p.shape[0],), cap)
