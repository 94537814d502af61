"""Robot.sphere_lever_arms: bounds on how fast each joint moves each sphere, against numeric
derivatives of the posed spheres."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchplan.robot import Robot

# spheres on every link of the toy robot: behind a prismatic, a continuous, a revolute and a
# mimic joint (multiplier -2), off their axes
TOY_SPHERES = {
    "base": [[0.05, 0.0, 0.0, 0.05]],
    "slider": [[0.0, 0.1, 0.0, 0.03]],
    "arm": [[0.1, 0.0, 0.02, 0.02], [0.25, 0.03, 0.0, 0.02]],
    "tip": [[0.02, 0.05, 0.01, 0.01]],
    "follower": [[0.03, 0.02, 0.0, 0.01]],
}


def _speed_bounds(robot: Robot) -> np.ndarray:
    """(dof, S) metres per unit of each dof, from the lever arms (as motion bounds sum them)."""
    arms = robot.sphere_lever_arms()
    per_dof = np.zeros((robot.dof, arms.contrib.shape[1]))
    for k, j in enumerate(arms.link_dof.tolist()):
        if j >= 0:
            per_dof[j, k] = 1.0
    return per_dof @ arms.contrib.T


def _speeds(robot: Robot, q: torch.Tensor, h: float = 1e-6) -> torch.Tensor:
    """(B, dof, S) |d centre_s / d q_j| at configurations q (B, dof), by central differences."""
    out = []
    for j in range(robot.dof):
        step = torch.zeros_like(q)
        step[:, j] = h
        diff = robot.spheres(q + step)[..., :3] - robot.spheres(q - step)[..., :3]
        out.append(diff.norm(dim=-1) / (2 * h))
    return torch.stack(out, 1)


@pytest.mark.parametrize("name", ["toy", "panda"])
def test_lever_arms_bound_every_sphere_speed(name, toy_urdf, request):
    if name == "toy":
        robot = Robot.from_urdf(toy_urdf, spheres=TOY_SPHERES, self_collision_samples=0)
    else:
        robot = request.getfixturevalue("builtin_panda")
    robot = robot.to(dtype=torch.float64)
    arms = robot.sphere_lever_arms()
    s_count, l_count = robot.num_spheres, len(robot.link_names)
    assert arms.contrib.shape == (s_count, l_count) and arms.contrib.dtype == np.float64
    assert arms.link_dof.shape == (l_count,) and len(arms.moving) == s_count
    for s, links in enumerate(arms.moving):  # a lever arm exactly where a joint moves the sphere
        assert set(np.nonzero(arms.contrib[s])[0].tolist()) <= links
        assert all(arms.link_dof[k] >= 0 for k in links)
    g = torch.Generator().manual_seed(0)
    inset = 1e-3 * (robot.upper - robot.lower)  # room for the differences' steps
    q = (
        robot.lower
        + inset
        + torch.rand(256, robot.dof, generator=g, dtype=torch.float64)
        * (robot.upper - robot.lower - 2 * inset)
    )
    bound = torch.as_tensor(_speed_bounds(robot))
    speed = _speeds(robot, q)
    assert bool((speed <= bound + 1e-7).all())  # differences are good to about 1e-9
    # the bound is not vacuous: every joint moves some sphere at a good part of its bound
    moved = bound > 0
    assert bool(moved.any(1).all())
    ratio = (speed.amax(0) / bound.clamp(min=1e-12))[moved]
    assert float(ratio.max()) > 0.5


def test_lever_arms_of_a_mimic_joint_scale_with_its_multiplier(toy_urdf):
    robot = Robot.from_urdf(toy_urdf, spheres=TOY_SPHERES, self_collision_samples=0)
    arms = robot.sphere_lever_arms()
    follower = robot.link_names.index("follower")
    tip = robot.link_names.index("tip")
    assert arms.link_dof[follower] == arms.link_dof[tip] >= 0  # both driven by the wrist
    s = int((robot.sphere_links == follower).nonzero()[0])
    # the follower's sphere: 0.03 m along x, 0.02 m along y from its z axis; multiplier -2
    assert arms.contrib[s, follower] == pytest.approx(2 * np.hypot(0.03, 0.02))
