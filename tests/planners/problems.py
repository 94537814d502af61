"""Small planning problems with exact validity functions, shared by the planner tests.

Each validity function takes ``q (B, dof)`` (or ``(P, B, dof)`` for the stacked ones) and returns
a bool tensor; ``margin`` inflates the obstacles, so that a path checked against an inflated world
at resolution ``res`` is provably valid in the plain world at any resolution when
``margin >= res / 2`` times the largest speed of a body point per unit of the metric.
"""

from __future__ import annotations

import math

import torch

from torchplan._rotations import euler_to_matrix
from torchplan.planners import BoxSpace, SE3Space


def discs_validity(centres: torch.Tensor, radii: torch.Tensor, margin: float = 0.0):
    """A point in the plane, valid outside every disc (centres (K, 2), radii (K,))."""

    def valid(q: torch.Tensor) -> torch.Tensor:
        d = (q[..., None, :] - centres.to(q)).norm(dim=-1)
        return (d > radii.to(q) + margin).all(-1)

    return valid


def random_discs(count: int = 25, seed: int = 0, radius: tuple[float, float] = (0.04, 0.09)):
    """Random discs in the unit square, keeping the corners (0.05, 0.05), (0.95, 0.95) free."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.rand(count, 2, generator=g) * 0.8 + 0.1
    radii = torch.rand(count, generator=g) * (radius[1] - radius[0]) + radius[0]
    corners = torch.tensor([[0.05, 0.05], [0.95, 0.95]])
    far = (torch.cdist(centres, corners) > radii[:, None] + 0.03).all(1)
    return centres[far], radii[far]


def wall_validity(gap: float = 0.04, thickness: float = 0.1, margin: float = 0.0):
    """A point in the unit square; a vertical wall at x = 0.5 with one gap around y = 0.5."""

    def valid(q: torch.Tensor) -> torch.Tensor:
        x, y = q[..., 0], q[..., 1]
        in_wall_x = (x - 0.5).abs() < thickness / 2 + margin
        in_gap = (y - 0.5).abs() < gap / 2 - margin
        return ~(in_wall_x & ~in_gap)

    return valid


def walled_off_validity():
    """A point in the unit square with a closed wall at x = 0.5: no start left reaches the right."""

    def valid(q: torch.Tensor) -> torch.Tensor:
        return (q[..., 0] - 0.5).abs() > 0.05

    return valid


def unit_square() -> BoxSpace:
    return BoxSpace([0.0, 0.0], [1.0, 1.0], resolution=0.005)


# --- a free-flying rod among walls with doors (a small piano mover's problem) ------------------

ROD_HALF_LENGTH = 0.6
ROD_RADIUS = 0.08
ROD_SPHERES = 7


def _rod_points() -> torch.Tensor:
    x = torch.linspace(-ROD_HALF_LENGTH, ROD_HALF_LENGTH, ROD_SPHERES)
    return torch.stack([x, torch.zeros_like(x), torch.zeros_like(x)], -1)


def rooms_boxes(door_width: float = 0.5, door_height: float = 1.0) -> torch.Tensor:
    """(K, 2, 3) axis-aligned boxes (min, max): two walls across a 6 x 2 x 1.5 hall, each with
    a door of the given width and height at a different place, so the rod must turn."""
    boxes = []
    for x, yc in ((2.0, 0.5), (4.0, 1.5)):
        lo_y, hi_y = yc - door_width / 2, yc + door_width / 2
        t = 0.05
        boxes.append([[x - t, 0.0, 0.0], [x + t, lo_y, 1.5]])
        boxes.append([[x - t, hi_y, 0.0], [x + t, 2.0, 1.5]])
        boxes.append([[x - t, lo_y, door_height], [x + t, hi_y, 1.5]])
    return torch.tensor(boxes)


def rod_space(resolution: float = 0.04) -> SE3Space:
    lo = torch.tensor([0.0, 0.0, 0.0])
    hi = torch.tensor([6.0, 2.0, 1.5])
    return SE3Space(lo, hi, rotation_weight=ROD_HALF_LENGTH, resolution=resolution)


def rod_validity(boxes: torch.Tensor, margin: float = 0.0, bounds=((0, 0, 0), (6, 2, 1.5))):
    """The rod's spheres inside the hall's bounds and outside every box. q: (..., 6)."""
    body = _rod_points()
    lo_b, hi_b = (
        torch.tensor(bounds[0], dtype=torch.float32),
        torch.tensor(bounds[1], dtype=torch.float32),
    )
    r = ROD_RADIUS + margin

    def valid(q: torch.Tensor) -> torch.Tensor:
        rot = euler_to_matrix(q[..., 3:])
        c = q[..., None, :3] + (rot @ body.to(q).T).transpose(-1, -2)  # (..., S, 3)
        inside = ((c - r >= lo_b.to(q)) & (c + r <= hi_b.to(q))).all(-1).all(-1)
        lo, hi = boxes[:, 0].to(q), boxes[:, 1].to(q)
        centre, half = (lo + hi) / 2, (hi - lo) / 2
        gap = ((c[..., None, :] - centre).abs() - half).clamp(min=0).square().sum(-1)  # (..., S, K)
        return inside & (gap > r * r).all(-1).all(-1)

    return valid


ROD_START = torch.tensor([0.8, 1.0, 0.5, 0.3, 0.0, 0.0])
ROD_GOAL = torch.tensor([5.2, 1.0, 0.5, -0.4, 0.2, 1.0])

# the largest speed of a rod point per unit of the SE3 metric with rotation weight = half length:
# |dp| <= |dx| + half_length * dθ <= √2 d
ROD_SPEED = math.sqrt(2.0)
