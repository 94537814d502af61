"""Signed distances from points to primitive shapes, batched over points and shapes.

Each function takes points already expressed in the shape's local frame where that helps (boxes,
cylinders), broadcasts over leading dimensions, and returns the signed distance: positive
outside, zero on the surface, negative inside (minus the depth). The formulas are the exact
Euclidean distances, continuous everywhere and differentiable away from the medial axis and the
surface edges, so gradients are usable by optimisers and ``gradcheck``.
"""

from __future__ import annotations

import torch

__all__ = [
    "box_distance",
    "capsule_distance",
    "cylinder_distance",
    "exact_matmul",
    "sphere_distance",
]


def exact_matmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b`` (batched) at full precision, even where float32 matmuls may use TF32.

    Distances and cell indices must not lose bits to TF32 (10-bit mantissa) on CUDA; there the
    product is summed elementwise instead when ``torch.get_float32_matmul_precision()`` allows
    reduced precision.
    """
    if (
        a.device.type == "cuda"
        and a.dtype == torch.float32
        and torch.get_float32_matmul_precision() != "highest"
    ):
        return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)
    return a @ b


def _combine(outside_parts: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Exact signed distance from per-axis excesses ``q`` (positive = beyond the face).

    ``|max(q, 0)| + min(max_i q_i, 0)``: the Euclidean norm of the excess outside, the negative
    depth to the nearest face inside.
    """
    outside = outside_parts.clamp_min(0).norm(dim=dim)
    inside = outside_parts.amax(dim=dim).clamp_max(0)
    return outside + inside


def box_distance(p_local: torch.Tensor, half_extents: torch.Tensor) -> torch.Tensor:
    """Signed distance to axis-aligned boxes centred at the origin of their frame.

    p_local: (..., 3) points in the box frame; half_extents: (..., 3) broadcastable.
    Returns (...,).
    """
    return _combine(p_local.abs() - half_extents)


def cylinder_distance(
    p_local: torch.Tensor, radius: torch.Tensor, half_height: torch.Tensor
) -> torch.Tensor:
    """Signed distance to solid cylinders along their local z axis, centred at the origin.

    p_local: (..., 3) points in the cylinder frame; radius, half_height: (...) broadcastable.
    Returns (...,).
    """
    radial = torch.hypot(p_local[..., 0], p_local[..., 1]) - radius
    axial = p_local[..., 2].abs() - half_height
    return _combine(torch.stack([radial, axial], -1))


def capsule_distance(
    points: torch.Tensor, a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor
) -> torch.Tensor:
    """Signed distance to capsules (segments ``a``–``b`` swept by a ball of ``radius``).

    points: (..., 3); a, b: (..., 3); radius: (...) broadcastable. Returns (...,).
    A degenerate segment (a == b) is a sphere.
    """
    ab = b - a
    ap = points - a
    denom = (ab * ab).sum(-1).clamp_min(torch.finfo(ab.dtype).tiny)
    t = ((ap * ab).sum(-1) / denom).clamp(0, 1)
    return (ap - t.unsqueeze(-1) * ab).norm(dim=-1) - radius


def sphere_distance(
    points: torch.Tensor, center: torch.Tensor, radius: torch.Tensor
) -> torch.Tensor:
    """Signed distance to balls: ``|p - c| - r``. points, center: (..., 3); radius: (...)."""
    return (points - center).norm(dim=-1) - radius
