"""A world's primitives as frames and parameters per kind, and exact triangle tests against them.

:class:`Obstacles` holds, for each primitive kind (boxes, cylinders, capsules, balls) of P
worlds (P = 1 for a single world), each obstacle's rotation ``rot`` (P, K, 3, 3) (columns are
its local axes in the world), its centre (P, K, 3), its parameters (P, K, 3) as
:func:`~torchplan.collision._trigeom.primitive_sdf` takes them, and which entries are real
(stacked worlds pad kinds with inert entries). A capsule's frame has z along its segment.

:func:`triangle_hits` decides whether triangles come within ``margin`` of a primitive
(``min over the triangle of the signed distance <= margin``), in the primitive's frame, never
calling a hit free: exactly for ``margin <= 0`` (the set ``sdf <= margin`` of a box or a cylinder
is the box or cylinder shrunk by ``-margin``) and for capsules and balls at any margin (grown
radius); for ``margin > 0`` a box or cylinder is first tested grown by ``margin`` (a superset)
and the triangles that meet it are bounded by alternating projections
(:func:`~torchplan.collision._trigeom.triangle_primitive_bounds`), those left undecided counted
as hits. Every test is made ``slack`` metres looser, to absorb rounding.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from torchplan._rotations import quat_xyzw_to_matrix
from torchplan.collision._trigeom import (
    BOX,
    CAPSULE,
    CYLINDER,
    SPHERE,
    barycentric_point,
    closest_on_triangle,
    segment_triangle_distance,
    triangle_box_separation,
    triangle_cylinder_intersects,
    triangle_primitive_bounds,
)

__all__ = ["KindTable", "Obstacles", "slack_for", "triangle_hits", "triangle_lower_bound"]


def slack_for(dtype: torch.dtype) -> float:
    """Metres every exact test is loosened by: 64 ulps at 1 m (at least a nanometre)."""
    return max(1e-9, 64 * torch.finfo(dtype).eps)


class KindTable(NamedTuple):
    """The obstacles of one kind in P worlds."""

    kind: int
    rot: torch.Tensor  # (P, K, 3, 3)
    centre: torch.Tensor  # (P, K, 3)
    params: torch.Tensor  # (P, K, 3)
    real: torch.Tensor  # (P, K) bool


class Obstacles:
    """The primitives of a :class:`~torchplan.World` (single or stacked) per kind."""

    def __init__(self, world) -> None:
        dtype, device = world.dtype, world.device
        stacked = world.batch_size is not None
        counts = world.counts
        tables = []
        for kind, name in (
            (BOX, "cuboids"),
            (CYLINDER, "cylinders"),
            (CAPSULE, "capsules"),
            (SPHERE, "spheres"),
        ):
            rows = getattr(world, name)
            rows = rows if stacked else rows.unsqueeze(0)
            if rows.shape[1] == 0:
                continue
            p, k = rows.shape[:2]
            real = torch.arange(k, device=device) < counts[name].to(device)[:, None]
            params = torch.zeros(p, k, 3, dtype=dtype, device=device)
            if kind == BOX:
                rot, centre = quat_xyzw_to_matrix(rows[..., 3:7]), rows[..., :3]
                params = rows[..., 7:10] / 2
            elif kind == CYLINDER:
                rot, centre = quat_xyzw_to_matrix(rows[..., 3:7]), rows[..., :3]
                params[..., 0], params[..., 1] = rows[..., 8], rows[..., 7] / 2
            elif kind == CAPSULE:
                a, b = rows[..., :3], rows[..., 3:6]
                centre, rot = (a + b) / 2, _frame_along(b - a)
                params[..., 0], params[..., 1] = rows[..., 6], (b - a).norm(dim=-1) / 2
            else:
                centre = rows[..., :3]
                rot = torch.eye(3, dtype=dtype, device=device).expand(p, k, 3, 3).clone()
                params[..., 0] = rows[..., 3]
            tables.append(KindTable(kind, rot.contiguous(), centre.contiguous(), params, real))
        self.tables = tables

    def __len__(self) -> int:
        return len(self.tables)

    def to(self, device, dtype) -> Obstacles:
        out = Obstacles.__new__(Obstacles)
        out.tables = [
            KindTable(
                t.kind,
                t.rot.to(device, dtype),
                t.centre.to(device, dtype),
                t.params.to(device, dtype),
                t.real.to(device),
            )
            for t in self.tables
        ]
        return out


def _frame_along(axis: torch.Tensor) -> torch.Tensor:
    """Rotations (..., 3, 3) whose third column is the unit ``axis`` (..., 3) (z for zero)."""
    norm = axis.norm(dim=-1, keepdim=True)
    z = torch.zeros_like(axis)
    z[..., 2] = 1.0
    z = torch.where(norm > 0, axis / norm.clamp_min(1e-300), z)
    helper = torch.zeros_like(axis)
    use_x = z[..., 0].abs() < 0.9
    helper[..., 0] = use_x.to(axis.dtype)
    helper[..., 1] = (~use_x).to(axis.dtype)
    x = torch.linalg.cross(helper, z)
    x = x / x.norm(dim=-1, keepdim=True)
    y = torch.linalg.cross(z, x)
    return torch.stack([x, y, z], -1)


def triangle_hits(
    kind: int,
    tri: torch.Tensor,
    params: torch.Tensor,
    margin: float,
    slack: float,
    iterations: int = 24,
) -> torch.Tensor:
    """Whether triangles (M, 3, 3) in the primitive's frame may come within ``margin`` of it
    (params (M, 3)) -> (M,) bool; never False for a triangle that does (see the module
    docstring)."""
    reach = margin + slack
    if kind == SPHERE or kind == CAPSULE:
        radius = params[:, 0] + reach
        if kind == SPHERE:
            a, b, c = tri.unbind(-2)
            origin = torch.zeros_like(a)
            w = closest_on_triangle(origin, a, b, c)
            dist = barycentric_point(w, a, b, c).norm(dim=-1)
        else:
            tip = torch.zeros_like(tri[:, 0])
            tip[:, 2] = params[:, 1]
            dist = segment_triangle_distance(-tip, tip, tri)
        return (radius >= 0) & (dist <= radius)
    if margin <= 0:
        if kind == BOX:
            half = params + reach
            return (half >= 0).all(-1) & (triangle_box_separation(tri, half.clamp_min(0)) <= 0)
        radius, height = params[:, 0] + reach, params[:, 1] + reach
        ok = (radius >= 0) & (height >= 0)
        return ok & triangle_cylinder_intersects(tri, radius.clamp_min(0), height.clamp_min(0))
    if kind == BOX:
        near = ~(triangle_box_separation(tri, params) > reach)
    else:
        near = triangle_cylinder_intersects(tri, params[:, 0] + reach, params[:, 1] + reach)
    rows = torch.nonzero(near).flatten()
    if rows.numel():
        lower, _, _ = triangle_primitive_bounds(
            kind, tri[rows], params[rows], iterations, target=margin - slack
        )
        near[rows] = ~(lower > reach)
    return near


def triangle_lower_bound(
    kind: int, tri: torch.Tensor, params: torch.Tensor, iterations: int, slack: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Certified bounds of ``min over the triangle of the primitive's signed distance`` for
    triangles (M, 3, 3) in its frame: (lower (M,), upper (M,), barycentric weights (M, 3) of
    the best point). Exact (lower = upper) for balls and, away from contact, tightened by the
    separating axes of boxes; ``lower`` is lowered by ``slack``."""
    lower, upper, best = triangle_primitive_bounds(kind, tri, params, iterations)
    if kind == BOX:  # a separating axis's gap bounds the distance of disjoint sets
        gap = triangle_box_separation(tri, params)
        lower = torch.where(gap > 0, torch.maximum(lower, gap), lower)
    return lower - slack, upper, best
