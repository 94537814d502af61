"""CollisionChecker on a small fake arm: validity, clearance, motions against naive references."""

from __future__ import annotations

import math

import pytest
import torch
from collision_helpers import FakeArm, arm_world, naive_valid

import torchplan as tp
from torchplan.collision import CheckerConfig, MotionCheck
from torchplan.errors import DeviceError, DTypeError, InputError, NonFiniteError, ShapeError


def _random_q(robot, n, seed=0, spill=0.1):
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, robot.dof, generator=g, dtype=robot.dtype) * (1 + 2 * spill) - spill
    return (robot.lower + u * (robot.upper - robot.lower)).to(robot.device)


# a box just beyond the elbow, under the forearm of the straight arm (the arm is at z = 0.3)
HAND_BOX = [[0.65, 0.0, 0.1, 0, 0, 0, 1, 0.1, 0.1, 0.2]]


def test_hand_checked_configurations(arm):
    world = tp.World(cuboids=HAND_BOX, dtype=torch.float64)
    checker = tp.CollisionChecker(arm, world)
    q = torch.tensor(
        [
            [0.0, 0.0, 0.0],  # straight: forearm 6 cm above the box top -> valid
            [0.0, 0.2, 0.0],  # shoulder pitched down: forearm sphere 1.2 cm from the box face
            [3 * math.pi, 0.0, 0.0],  # continuous base joint, wrapped: pointing along -x
            [0.0, 1.6, 0.0],  # beyond the shoulder's limit 1.5: invalid, not an error
            [0.0, 0.0, -2.5],  # forearm folded back up over the arm: clear of the base
            [0.0, 0.0, 2.85],  # forearm folded back down onto the base: self-collision
        ],
        dtype=torch.float64,
    )
    assert checker.is_valid(q).tolist() == [True, False, True, False, True, False]
    d = checker.distance(q)
    assert d[0].item() == pytest.approx(0.06, abs=1e-9)  # 0.3 - 0.04 - 0.2
    assert d[1].item() < 0
    # a 7 cm margin makes the straight arm invalid too
    tight = tp.CollisionChecker(arm, world, margin=0.07)
    assert not tight.is_valid(q[:1]).item()


@pytest.mark.parametrize("compaction", ["staged", "bounded"])
@pytest.mark.parametrize("broadphase", [True, False])
@pytest.mark.parametrize("margin", [0.0, 0.03])
@pytest.mark.parametrize("self_collision", [True, False])
def test_is_valid_matches_naive_reference(device, broadphase, margin, self_collision, compaction):
    robot = FakeArm(device=device)
    world = arm_world(device=device)
    config = CheckerConfig(
        broadphase=broadphase,
        broadphase_min_spheres=1,
        chunk_size=700,
        cull_resolution=0.03,
        compaction=compaction,
    )
    checker = tp.CollisionChecker(robot, world, margin, self_collision, config=config)
    q = _random_q(robot, 4000, seed=1)
    got = checker.is_valid(q)
    ref = naive_valid(robot, world, q, margin, self_collision)
    assert got.dtype == torch.bool and got.device == q.device and got.shape == (4000,)
    assert torch.equal(got, ref)
    # the sample exercises every way to fail
    in_limits = ((q >= robot.lower) & (q <= robot.upper) | robot.continuous).all(-1)
    s = robot.spheres(q)
    hits_world = (world.distance(s[..., :3]) - s[..., 3]).amin(-1) <= margin
    assert 0.05 < (~ref).float().mean() < 0.95
    assert (~in_limits).any() and (in_limits & hits_world).any()
    if self_collision:
        selfish = in_limits & ~hits_world & ~ref
        assert selfish.any()


def test_float32_and_float64_agree():
    q64 = _random_q(FakeArm(), 3000, seed=2)
    c64 = tp.CollisionChecker(FakeArm(), arm_world())
    c32 = c64.to(dtype=torch.float32)
    assert c32.dtype == torch.float32 and c32.world.dtype == torch.float32
    v32, v64 = c32.is_valid(q64.float()), c64.is_valid(q64)
    d64 = c64.distance(q64)
    # they may only differ where the clearance is within float32 rounding of zero
    differ = v32 != v64
    assert (d64[differ].abs() < 1e-5).all()
    assert c32.distance(q64.float()).dtype == torch.float32


def test_distance_matches_dense_minimum_and_validity(device):
    robot, world = FakeArm(device=device), arm_world(device=device)
    checker = tp.CollisionChecker(robot, world, config=CheckerConfig(chunk_size=999))
    q = _random_q(robot, 3000, seed=3, spill=0.0)
    s = robot.spheres(q)
    p = robot.self_collision_pairs
    world_gap = (world.distance(s[..., :3]) - s[..., 3]).amin(-1)
    self_gap = (
        (s[:, p[:, 0], :3] - s[:, p[:, 1], :3]).norm(dim=-1) - s[:, p[:, 0], 3] - s[:, p[:, 1], 3]
    ).amin(-1)
    d = checker.distance(q)
    torch.testing.assert_close(d, torch.minimum(world_gap, self_gap))
    assert torch.equal(d > 0, checker.is_valid(q))


def test_distance_gradcheck_float64(arm):
    checker = tp.CollisionChecker(arm, arm_world())
    q = _random_q(arm, 64, seed=4, spill=0.0)
    d = checker.distance(q)
    # keep configurations whose nearest two contacts are not tied (the min is smooth there)
    keep = d.abs() > 0.01
    q = q[keep][:8].clone().requires_grad_(True)
    assert q.shape[0] == 8
    assert torch.autograd.gradcheck(checker.distance, (q,), eps=1e-6, atol=1e-5)


def _naive_edge(checker, a, b, resolution):
    """A Python loop over the states of one edge: (valid, free_fraction)."""
    delta = b - a
    wrap = checker.robot.continuous
    delta = torch.where(wrap, torch.remainder(delta + math.pi, 2 * math.pi) - math.pi, delta)
    n = max(1, math.ceil(float(delta.norm()) / resolution))
    for i in range(n + 1):
        if not checker.is_valid((a + (i / n) * delta)[None]).item():
            return False, max(i - 1, 0) / n
    return True, 1.0


@pytest.mark.parametrize("compaction", ["staged", "bounded"])
def test_motion_checks_match_a_naive_loop(device, compaction):
    robot, world = FakeArm(device=device), arm_world(device=device)
    config = CheckerConfig(chunk_size=300, compaction=compaction)
    checker = tp.CollisionChecker(robot, world, config=config)
    q0 = _random_q(robot, 150, seed=5, spill=0.0)
    q1 = q0 + 0.8 * (
        torch.rand(q0.shape, generator=torch.Generator().manual_seed(6), dtype=q0.dtype).to(device)
        - 0.5
    )
    valid = checker.is_motion_valid(q0, q1, resolution=0.05)
    motion = checker.check_motion(q0, q1, resolution=0.05)
    assert isinstance(motion, MotionCheck)
    assert torch.equal(valid, motion.valid)
    ref = [_naive_edge(checker, a, b, 0.05) for a, b in zip(q0, q1)]
    assert valid.tolist() == [r[0] for r in ref]
    assert motion.free_fraction.tolist() == pytest.approx([r[1] for r in ref], abs=1e-12)
    assert 0.1 < valid.float().mean() < 0.9
    assert ((motion.free_fraction > 0) & (motion.free_fraction < 1)).any()


def test_motion_takes_the_short_way_round_continuous_joints(arm):
    # a small ball straight along -x: the base turning from +3 to -3 rad takes the short way,
    # through pi (0.28 rad), where the arm points at the ball; the long way, through 0, is free
    world = tp.World(spheres=[[-0.9, 0.0, 0.3, 0.03]], dtype=torch.float64)
    checker = tp.CollisionChecker(arm, world)
    q0 = torch.tensor([[3.0, 0.0, 0.0]], dtype=torch.float64)
    q1 = torch.tensor([[-3.0, 0.0, 0.0]], dtype=torch.float64)
    assert checker.is_valid(torch.cat([q0, q1])).tolist() == [True, True]
    assert not checker.is_valid(torch.tensor([[math.pi, 0.0, 0.0]], dtype=torch.float64)).item()
    assert not checker.is_motion_valid(q0, q1, 0.01).item()
    # 0.28 rad at 0.01 rad: 29 steps; the first 14 are free
    assert checker.check_motion(q0, q1, 0.01).free_fraction.item() < 0.5
    # the long way round as two short edges through 0 is free
    mid = torch.zeros(1, 3, dtype=torch.float64)
    assert checker.is_motion_valid(torch.cat([q0, mid]), torch.cat([mid, q1]), 0.01).all()


def test_stacked_world_checks_each_problem_against_its_world():
    robot = FakeArm()
    worlds = [
        arm_world(),
        tp.World(cuboids=HAND_BOX, dtype=torch.float64),
        tp.World(dtype=torch.float64),
    ]
    stacked = tp.CollisionChecker(robot, tp.World.stack(worlds))
    singles = [tp.CollisionChecker(robot, w) for w in worlds]
    assert stacked.batch_size == 3
    q = torch.stack([_random_q(robot, 500, seed=10 + i) for i in range(3)])
    got = stacked.is_valid(q)
    assert got.shape == (3, 500)
    for i, c in enumerate(singles):
        assert torch.equal(got[i], c.is_valid(q[i]))
    d = stacked.distance(q)
    for i, c in enumerate(singles):
        torch.testing.assert_close(d[i], c.distance(q[i]))
    q1 = q + 0.3
    mv = stacked.is_motion_valid(q, q1)
    cm = stacked.check_motion(q, q1)
    for i, c in enumerate(singles):
        assert torch.equal(mv[i], c.is_motion_valid(q[i], q1[i]))
        torch.testing.assert_close(cm.free_fraction[i], c.check_motion(q[i], q1[i]).free_fraction)
    with pytest.raises(ShapeError, match=r"\(3, B, 3\)"):
        stacked.is_valid(q[0])


def test_empty_world_and_no_self_pairs(arm):
    checker = tp.CollisionChecker(arm, tp.World(dtype=torch.float64), self_collision=False)
    q = _random_q(arm, 100, seed=7, spill=0.0)
    assert checker.is_valid(q).all()
    assert torch.isinf(checker.distance(q)).all()
    assert checker.is_valid(q[:0]).shape == (0,)
    assert checker.is_motion_valid(q[:0], q[:0]).shape == (0,)


def test_deterministic(arm):
    checker = tp.CollisionChecker(arm, arm_world())
    q = _random_q(arm, 2000, seed=8)
    assert torch.equal(checker.is_valid(q), checker.is_valid(q))
    assert torch.equal(
        checker.is_motion_valid(q[:-1], q[1:]), checker.is_motion_valid(q[:-1], q[1:])
    )


def test_bad_input(arm):
    checker = tp.CollisionChecker(arm, arm_world())
    q = _random_q(arm, 4)
    with pytest.raises(ShapeError, match=r"\(B, 3\)"):
        checker.is_valid(q[:, :2])
    with pytest.raises(DTypeError):
        checker.is_valid(q.long())
    with pytest.raises(DTypeError, match="float64"):
        checker.is_valid(q.float())
    with pytest.raises(NonFiniteError):
        checker.is_valid(torch.where(q > 0, float("nan"), q))
    with pytest.raises(DeviceError):
        checker.is_valid(q.to("meta"))
    with pytest.raises(InputError, match="is_valid"):
        checker.is_valid(q.tolist())
    with pytest.raises(ShapeError, match="differ"):
        checker.is_motion_valid(q, q[:2])
    with pytest.raises(InputError, match="resolution"):
        checker.is_motion_valid(q, q, resolution=0)
    with pytest.raises(NonFiniteError):
        checker.distance(q * float("inf"))
    with pytest.raises(DeviceError, match="the robot is on cpu"):
        tp.CollisionChecker(arm, tp.World(device="meta"))
    with pytest.raises(InputError, match="expected a torchplan\\.World"):
        tp.CollisionChecker(arm, "scene.yaml")
    with pytest.raises(InputError, match="without"):
        tp.CollisionChecker(object(), arm_world())
    with pytest.raises(InputError, match="margin"):
        tp.CollisionChecker(arm, arm_world(), margin=float("nan"))
    with pytest.raises(InputError, match="chunk_size"):
        tp.CollisionChecker(arm, arm_world(), config=CheckerConfig(chunk_size=0))
    with pytest.raises(InputError, match="compaction"):
        tp.CollisionChecker(arm, arm_world(), config=CheckerConfig(compaction="dense"))
    with pytest.raises(InputError, match="compile"):
        tp.CollisionChecker(arm, arm_world(), config=CheckerConfig(compile="yes"))


def test_self_pairs_that_are_not_whole_link_products():
    # a hand-picked pair list: pairs in either order, several link pairs, gaps in each block
    robot = FakeArm()
    robot.self_collision_pairs = torch.tensor([[0, 6], [0, 8], [11, 0], [7, 5], [2, 9]])
    world = tp.World(dtype=torch.float64)
    checker = tp.CollisionChecker(robot, world)
    q = _random_q(robot, 3000, seed=9, spill=0.0)
    ref = naive_valid(robot, world, q)
    assert torch.equal(checker.is_valid(q), ref)
    assert 0.05 < (~ref).float().mean() < 0.5  # the elbow pair (5, 7) touches when folded
    s = robot.spheres(q)
    p = robot.self_collision_pairs
    gap = (s[:, p[:, 0], :3] - s[:, p[:, 1], :3]).norm(dim=-1) - s[:, p[:, 0], 3] - s[:, p[:, 1], 3]
    torch.testing.assert_close(checker.distance(q), gap.amin(-1))


def test_world_grid_is_built_once_batches_make_it_pay(arm):
    world = arm_world()
    checker = tp.CollisionChecker(arm, world, config=CheckerConfig(broadphase_min_spheres=6000))
    q = _random_q(arm, 2000, seed=11)
    small = checker.is_valid(q[:100])  # 1,200 spheres: tested exactly, no grid
    assert checker._grid is None
    assert torch.equal(small, naive_valid(arm, world, q[:100]))
    assert torch.equal(checker.is_valid(q), naive_valid(arm, world, q))  # 24,000 spheres
    assert checker._grid is not None


@pytest.mark.parametrize("margin", [0.0, 0.01, -0.01])
def test_self_pair_block_culling_matches_every_pair(margin):
    """The bounding-sphere skip of self-pair blocks only drops tests that cannot fail."""
    robot = tp.Robot.builtin("panda")
    checker = tp.CollisionChecker(robot, tp.World(), margin=margin)
    g = torch.Generator().manual_seed(5)
    q = robot.lower + (robot.upper - robot.lower) * torch.rand(3000, robot.dof, generator=g)
    spheres = robot.spheres(q)
    got = checker._self.colliding(spheres, margin)
    i, j = robot.self_collision_pairs.unbind(1)
    gap = (spheres[:, i, :3] - spheres[:, j, :3]).norm(dim=-1) - spheres[:, i, 3] - spheres[:, j, 3]
    sure, maybe = (gap < margin - 1e-5).any(1), (gap <= margin + 1e-5).any(1)
    assert (got | ~sure).all() and (~got | maybe).all()
    assert 0.05 < got.float().mean() < 0.95  # the sample has both verdicts
