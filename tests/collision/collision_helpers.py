"""A small fake robot that follows the Robot contract, worlds around it, a naive reference.

The fake arm has 3 joints: a continuous base yaw, then two pitch joints, with spheres along its
two moving links and one on the base; its self pairs are base-vs-forearm.
"""

from __future__ import annotations

import math

import torch

import torchplan as tp


def _rot(axis: str, angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    if axis == "z":
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    else:  # y
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


class FakeArm:
    """Follows the Robot contract: dof, limits, continuous, spheres(q), sphere_links, pairs."""

    dof = 3

    def __init__(self, dtype=torch.float64, device="cpu"):
        self.dtype, self.device = dtype, torch.device(device)
        kw = {"dtype": dtype, "device": self.device}
        self.lower = torch.tensor([-math.pi, -1.5, -3.0], **kw)
        self.upper = torch.tensor([math.pi, 1.5, 3.0], **kw)
        self.continuous = torch.tensor([True, False, False], device=self.device)
        base = [[0.0, 0.0, 0.15, 0.12]]
        upper_arm = [[0.1 * i, 0.0, 0.0, 0.05] for i in range(5)]
        forearm = [[0.1 * i, 0.0, 0.0, 0.04] for i in range(6)]
        self._local = torch.tensor(base + upper_arm + forearm, **kw)
        self.sphere_links = torch.tensor([0] + [1] * 5 + [2] * 6, device=self.device)
        self.self_collision_pairs = torch.tensor([[0, j] for j in range(6, 12)], device=self.device)

    def to(self, device=None, dtype=None):
        return FakeArm(dtype or self.dtype, device or self.device)

    def spheres(self, q: torch.Tensor) -> torch.Tensor:
        b = q.shape[0]
        r0 = _rot("z", q[:, 0])
        r1 = r0 @ _rot("y", q[:, 1])
        t1 = q.new_tensor([0.0, 0.0, 0.3]).expand(b, 3)
        r2 = r1 @ _rot("y", q[:, 2])
        t2 = t1 + r1 @ q.new_tensor([0.5, 0.0, 0.0])
        loc = self._local
        base = loc[:1, :3].expand(b, 1, 3)
        arm = (r1 @ loc[1:6, :3].T).transpose(1, 2) + t1[:, None]
        fore = (r2 @ loc[6:, :3].T).transpose(1, 2) + t2[:, None]
        centres = torch.cat([base, arm, fore], 1)
        radii = loc[:, 3].expand(b, -1).unsqueeze(-1)
        return torch.cat([centres, radii], -1)


def arm_world(dtype=torch.float64, device="cpu") -> tp.World:
    """Obstacles of every primitive kind within the arm's reach."""
    return tp.World(
        cuboids=[[0.45, 0.3, 0.2, 0.0, 0.0, 0.38268343, 0.92387953, 0.2, 0.1, 0.3]],
        cylinders=[[-0.4, 0.3, 0.3, 0.3826834, 0.0, 0.0, 0.9238795, 0.4, 0.06]],
        capsules=[[0.0, -0.5, 0.1, 0.3, -0.4, 0.6, 0.05]],
        spheres=[[-0.3, -0.35, 0.55, 0.1]],
        dtype=dtype,
        device=device,
    )


def naive_valid(robot, world, q, margin=0.0, self_collision=True) -> torch.Tensor:
    """The reference: limits, dense world distances and dense self pairs, no broad phase."""
    limited = ~robot.continuous
    inside = ((q >= robot.lower) & (q <= robot.upper)) | ~limited
    ok = inside.all(-1)
    s = robot.spheres(q)
    clear = (world.distance(s[..., :3]) - s[..., 3]).amin(-1) > margin
    ok &= clear
    if self_collision:
        p = robot.self_collision_pairs
        a, b = s[:, p[:, 0]], s[:, p[:, 1]]
        gap = (a[..., :3] - b[..., :3]).norm(dim=-1) - a[..., 3] - b[..., 3]
        ok &= (gap > margin).all(-1)
    return ok
