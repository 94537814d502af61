"""The environments' clearance kernels against torchplan's CollisionChecker and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchplan as tp
from torchplan.envs import (
    BoxScenes,
    SphereRobotClearance,
    load_discs,
    random_discs,
    random_panda_scenes,
    random_piano_rooms,
)
from torchplan.envs._kernels import disc_clearance
from torchplan.envs._tasks import _panda, _piano


def _uniform(n: int, d: int, seed: int = 0, device="cpu") -> torch.Tensor:
    return torch.rand(n, d, generator=torch.Generator().manual_seed(seed)).to(device)


def _near_configs(robot, scenes: BoxScenes, n: int, seed: int) -> torch.Tensor:
    """Configurations biased to touch obstacles: random ones, of which about half collide."""
    gen = torch.Generator().manual_seed(seed)
    return robot.sample(n, generator=gen)


@pytest.mark.parametrize("cap", [0.05, 0.2])
def test_panda_clearance_matches_collision_checker(cap):
    robot = _panda("cpu")
    n = 48
    scenes = random_panda_scenes(_uniform(n, 40, seed=1))
    q = _near_configs(robot, scenes, n, seed=2)
    got = SphereRobotClearance(robot, cap, mode="broadphase")(q, scenes, None)
    dense = SphereRobotClearance(robot, cap, mode="dense")(q, scenes, None)
    torch.testing.assert_close(got, dense, atol=1e-6, rtol=0)
    rows = scenes.world_boxes()
    for i in range(n):  # the oracle: one World and checker per scene
        checker = tp.CollisionChecker(robot, tp.World(cuboids=rows[i]))
        expected = checker.distance(q[i : i + 1]).clamp_max(cap)
        assert abs(float(expected) - float(got[i])) < 1e-4, i
        valid = bool(checker.is_valid(q[i : i + 1]))
        assert valid == bool(got[i] > 0 and robot.within_limits(q[i : i + 1])), i
    assert 0.1 < float((got > 0).float().mean()) < 0.95  # both outcomes are exercised


def test_scene_index_and_yaw_rotation():
    robot = _panda("cpu")
    scenes = random_panda_scenes(_uniform(5, 40, seed=3))
    q = robot.sample(20, generator=torch.Generator().manual_seed(4))
    index = torch.arange(20) % 5
    kernel = SphereRobotClearance(robot, 0.2)
    per_row = kernel(q, scenes, index)
    for i in range(20):
        one = kernel(q[i : i + 1], scenes.index(index[i : i + 1]), None)
        torch.testing.assert_close(per_row[i : i + 1], one, atol=1e-6, rtol=0)
    # turning the scene and the robot's base together changes nothing: rotate q's first joint
    turned = BoxScenes(scenes.yaw + 0.3, scenes.boxes)
    q_turned = q.clone()
    q_turned[:, 0] += 0.3
    keep = (q_turned[:, 0] <= robot.upper[0]).nonzero().flatten()
    a = kernel(q[keep], scenes, index[keep])
    b = kernel(q_turned[keep], turned, index[keep])
    torch.testing.assert_close(a, b, atol=2e-5, rtol=0)


def test_piano_clearance_matches_collision_checker():
    robot = _piano("cpu")
    scenes = random_piano_rooms(_uniform(6, 14, seed=5))
    lo, hi = robot.lower, robot.upper
    q = lo + torch.rand(60, 6, generator=torch.Generator().manual_seed(6)) * (hi - lo)
    index = torch.arange(60) % 6
    got = SphereRobotClearance(robot, 0.3, self_collision=False)(q, scenes, index)
    rows = scenes.world_boxes()
    for i in range(60):
        checker = tp.CollisionChecker(robot, tp.World(cuboids=rows[index[i]]))
        expected = checker.distance(q[i : i + 1]).clamp_max(0.3)
        assert abs(float(expected) - float(got[i])) < 1e-4, i


def test_kernel_device(device):
    robot = _panda(str(device))
    scenes = random_panda_scenes(_uniform(16, 40, seed=7, device=device))
    q = robot.sample(16, generator=torch.Generator().manual_seed(8))
    out = SphereRobotClearance(robot, 0.1)(q.to(device), scenes, None)
    ref = SphereRobotClearance(_panda("cpu"), 0.1, mode="dense")(
        q.cpu(), BoxScenes(scenes.yaw.cpu(), scenes.boxes.cpu()), None
    )
    assert out.device.type == device.type and out.shape == (16,)
    torch.testing.assert_close(out.cpu(), ref, atol=1e-5, rtol=0)


def test_disc_clearance_brute_force():
    bounds = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
    scenes = random_discs(_uniform(4, 30, seed=9), 10, (0.05, 0.1), bounds)
    p = torch.rand(4, 2, generator=torch.Generator().manual_seed(10))
    got = disc_clearance(p, 0.02, scenes.discs, cap=1.0)
    d = scenes.discs.numpy()
    for i in range(4):
        gaps = np.hypot(*(p[i].numpy()[:, None] - d[i, :, :2].T)) - d[i, :, 2] - 0.02
        assert abs(gaps.min() - float(got[i])) < 1e-6


def test_scene_generators_are_pure_and_well_formed():
    u = _uniform(64, 40, seed=11)
    a, b = random_panda_scenes(u), random_panda_scenes(u.clone())
    assert torch.equal(a.boxes, b.boxes) and torch.equal(a.yaw, b.yaw)
    assert a.boxes.shape == (64, 8, 6)
    assert bool((a.boxes[..., 3:] >= 0).all()) and bool((a.yaw.abs() <= math.pi).all())
    # every kind appears; each alone works
    for kind in ("table", "shelf", "cage"):
        one = random_panda_scenes(u, (kind,))
        assert torch.isfinite(one.boxes).all()
    rooms = random_piano_rooms(_uniform(8, 14, seed=12))
    assert rooms.boxes.shape == (8, 12, 6) and bool((rooms.yaw == 0).all())


def test_load_discs(shared, tmp_path):
    discs = load_discs(shared / "data" / "ompl2d" / "circle_obstacles.txt")
    assert discs.shape == (70, 3) and discs[0].tolist() == [27.0, 15.0, 5.0]
    with pytest.raises(ValueError, match="cannot read"):
        load_discs(tmp_path / "missing.txt")
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        load_discs(np.zeros((4, 2)))
    bad = tmp_path / "bad.txt"
    bad.write_text("header only\n")
    with pytest.raises(ValueError, match="line 1: expected 'id x y r'"):
        load_discs(bad)
