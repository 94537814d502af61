"""The probe-sphere stage of the staged world check: same verdicts as testing every sphere."""

from __future__ import annotations

import pytest
import torch
from collision_helpers import naive_valid

import torchplan as tp
from torchplan.collision import CheckerConfig
from torchplan.collision._broadphase import probe_spheres


def _rod(num: int = 40) -> torch.Tensor:
    """A 2 m rod of ``num`` spheres along x, radii growing towards one end (S, 4)."""
    x = torch.linspace(-1.0, 1.0, num, dtype=torch.float64)
    r = torch.linspace(0.03, 0.08, num, dtype=torch.float64)
    return torch.stack([x, torch.zeros_like(x), torch.zeros_like(x), r], -1)


def _boxes(count: int, seed: int, size: float = 0.4) -> list[list[float]]:
    g = torch.Generator().manual_seed(seed)
    centres = torch.rand(count, 3, generator=g, dtype=torch.float64) * 4.0
    sizes = 0.1 + size * torch.rand(count, 3, generator=g, dtype=torch.float64)
    return [[*c.tolist(), 0.0, 0.0, 0.0, 1.0, *s.tolist()] for c, s in zip(centres, sizes)]


def test_probe_spheres_are_spread_and_sized():
    spheres = _rod(40)
    probes = probe_spheres(spheres)
    assert probes.numel() == 6 and probes.unique().numel() == 6  # min(8, 40 // 6)
    assert int(probes[0]) == 39  # the largest first, then the far end
    assert int(probes[1]) == 0
    assert probe_spheres(_rod(11)).numel() == 0  # too few spheres to pay


@pytest.mark.parametrize("boxes", [3, 50])  # few configurations collide / most do
@pytest.mark.parametrize("margin", [0.0, 0.02])
def test_probe_stage_matches_every_sphere(boxes, margin):
    robot = tp.Robot.free_flyer(_rod(), [[0.0, 0.0, 0.0], [4.0, 4.0, 4.0]]).to(dtype=torch.float64)
    world = tp.World(
        cuboids=_boxes(boxes, seed=boxes, size=0.4 if boxes < 10 else 1.2), dtype=torch.float64
    )
    config = CheckerConfig(
        broadphase_min_spheres=1, chunk_size=500, compaction="staged", cull_resolution=0.1
    )
    checker = tp.CollisionChecker(robot, world, margin, config=config)
    g = torch.Generator().manual_seed(0)
    colliding = []
    for _ in range(3):  # later calls choose the stage from the earlier ones
        q = robot.lower + (robot.upper - robot.lower) * torch.rand(
            1500, 6, generator=g, dtype=torch.float64
        )
        got = checker.is_valid(q)
        assert torch.equal(got, naive_valid(robot, world, q, margin, self_collision=False))
        colliding.append(1.0 - got.double().mean().item())
    # both regimes are exercised: few and most configurations colliding
    assert (max(colliding) > 0.6) if boxes == 50 else (max(colliding) < 0.4)


def test_probe_stage_with_stacked_worlds():
    robot = tp.Robot.free_flyer(_rod(), [[0.0, 0.0, 0.0], [4.0, 4.0, 4.0]]).to(dtype=torch.float64)
    worlds = [tp.World(cuboids=_boxes(n, seed=n), dtype=torch.float64) for n in (120, 2, 60)]
    stacked = tp.World.stack(worlds)
    config = CheckerConfig(broadphase_min_spheres=1, compaction="staged", cull_resolution=0.1)
    checker = tp.CollisionChecker(robot, stacked, config=config)
    g = torch.Generator().manual_seed(1)
    q = robot.lower + (robot.upper - robot.lower) * torch.rand(
        3, 800, 6, generator=g, dtype=torch.float64
    )
    got = checker.is_valid(q)
    for p, world in enumerate(worlds):
        ref = naive_valid(robot, world, q[p], self_collision=False)
        assert torch.equal(got[p], ref)
