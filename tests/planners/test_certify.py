"""Certified local planning: motion bounds are upper bounds, certificates are never wrong."""

from __future__ import annotations

import pytest
import torch

import torchplan as tp
from torchplan.planners.certify import (
    MotionCertifier,
    SphereClearance,
    certify_motions,
    motion_bound,
    self_pair_blocks,
    world_lipschitz,
)
from torchplan.planners.space import BoxSpace, SE3Space, space_from_robot


@pytest.fixture(scope="module")
def panda():
    return tp.Robot.builtin("panda")


def _free_flyer():
    g = torch.Generator().manual_seed(3)
    centres = torch.rand(9, 3, generator=g) * torch.tensor([0.8, 0.3, 0.2]) - 0.2
    spheres = torch.cat([centres, torch.full((9, 1), 0.05)], 1)
    return tp.Robot.free_flyer(spheres, [[-2.0, -2.0, -2.0], [2.0, 2.0, 2.0]])


def _panda_world(device=None):
    balls = torch.tensor(
        [
            [0.45, 0.0, 0.45, 0.12],
            [0.3, 0.4, 0.3, 0.1],
            [0.3, -0.4, 0.6, 0.1],
            [0.0, 0.5, 0.8, 0.1],
            [-0.4, -0.2, 0.4, 0.12],
        ]
    )
    boxes = torch.tensor([[-0.3, 0.45, 0.5, 0, 0, 0.38, 0.92, 0.3, 0.1, 0.4]])
    return (
        tp.World(spheres=balls, cuboids=boxes).to(device)
        if device
        else tp.World(spheres=balls, cuboids=boxes)
    )


def _random_motions(robot, space, n, step, seed, checker=None):
    """n motions from random (valid, when a checker is given) configurations, ~step long."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = robot.lower.double().cpu(), robot.upper.double().cpu()
    q0 = lo + torch.rand(40 * n, robot.dof, generator=g, dtype=torch.float64) * (hi - lo)
    q0 = q0.to(device=robot.lower.device, dtype=robot.dtype)
    if checker is not None:
        q0 = q0[checker.is_valid(q0)]
    q0 = q0[:n]
    d = torch.randn(q0.shape, generator=g).to(q0)
    inset = 1e-3 * (robot.upper - robot.lower)  # not on a limit: rounding would cross it
    q1 = (q0 + step * d / d.norm(dim=-1, keepdim=True)).clamp(
        min=robot.lower + inset, max=robot.upper - inset
    )
    if checker is not None:
        keep = checker.is_valid(q1)
        q0, q1 = q0[keep], q1[keep]
    return q0, q1


def _dense_rates(robot, space, q0, q1, steps=400):
    """Largest displacement of each sphere centre between fractions s < t, over (t - s), measured
    on a dense grid of states along each motion: (E, S) metres per unit of t."""
    t = torch.linspace(0, 1, steps + 1, dtype=q0.dtype)
    e = q0.shape[0]
    states = space.interpolate(
        q0[:, None].expand(e, steps + 1, -1),
        q1[:, None].expand(e, steps + 1, -1),
        t[None].expand(e, -1),
    )
    c = robot.spheres(states.reshape(-1, robot.dof))[..., :3].reshape(e, steps + 1, -1, 3)
    step_rate = (c[:, 1:] - c[:, :-1]).norm(dim=-1).amax(1) * steps  # neighbouring states
    whole = (c[:, -1] - c[:, 0]).norm(dim=-1)  # the chord of the whole motion
    return torch.maximum(step_rate, whole), c


def test_panda_bound_is_an_upper_bound(panda):
    robot = panda.to(dtype=torch.float64)
    space = space_from_robot(robot)
    bound = motion_bound(robot, space)
    assert bound is not None and bound.kind == "joint"
    s = robot.num_spheres
    blocks = self_pair_blocks(robot)
    assert bound.coeff.shape == (robot.dof, s + len(blocks))
    for step in (0.3, 2.0):
        q0, q1 = _random_motions(robot, space, 48, step, seed=int(10 * step))
        lip = bound(space, q0, q1)
        rate, c = _dense_rates(robot, space, q0, q1)
        # sampled rates approach the true speed from below: the bound must hold with room
        assert bool((rate <= lip[:, :s] * (1 + 1e-6) + 1e-9).all())
        # and it is not vacuous: within a small factor of the fastest sphere
        assert float((lip[:, :s].amax(1) / rate.amax(1)).median()) < 4.0
        # self-collision blocks: the smallest gap of a block changes no faster than its bound
        for i, (a, b) in enumerate(blocks):
            gap = (c[:, :, a] - c[:, :, b]).norm(dim=-1).amin(-1)  # (E, T)
            change = (gap[:, 1:] - gap[:, :-1]).abs().amax(1) * (c.shape[1] - 1)
            assert bool((change <= lip[:, s + i] * (1 + 1e-6) + 1e-9).all()), i


def test_panda_bound_handles_wraps_and_zero_motions(panda):
    space = space_from_robot(panda)
    bound = motion_bound(panda, space)
    q = panda.lower[None] * 0.5
    assert bool((bound(space, q, q) == 0).all())


def test_free_flyer_bound_is_an_upper_bound():
    robot = _free_flyer().to(dtype=torch.float64)
    space = space_from_robot(robot)
    assert isinstance(space, SE3Space)
    bound = motion_bound(robot, space)
    assert bound is not None and bound.kind == "se3"
    g = torch.Generator().manual_seed(0)
    q0 = space.sample(torch.arange(64))
    q1 = space.sample(torch.arange(64, 128))
    # half of them short motions, the rest across the space and large rotations
    q1[:32, :3] = q0[:32, :3] + 0.2 * torch.randn(32, 3, generator=g, dtype=torch.float64)
    lip = bound(space, q0, q1)
    rate, _ = _dense_rates(robot, space, q0, q1, steps=600)
    assert bool((rate <= lip * (1 + 1e-6) + 1e-9).all())
    assert float((lip.amax(1) / rate.amax(1)).median()) < 2.0


def test_no_bound_for_foreign_spaces(panda):
    box = BoxSpace([0.0] * 3, [1.0] * 3)
    assert motion_bound(panda, box) is None  # wrong dof
    assert motion_bound(object(), space_from_robot(panda)) is None
    ff = _free_flyer()
    assert motion_bound(ff, BoxSpace(ff.lower, ff.upper)) is None  # not the SE(3) geodesic
    checker = tp.CollisionChecker(panda, _panda_world())
    assert MotionCertifier.for_checker(checker, box) is None
    assert MotionCertifier.for_checker(lambda q: q[:, 0] > 0, box) is None


def test_clearance_agrees_with_checker(panda):
    checker = tp.CollisionChecker(panda, _panda_world(), margin=0.01)
    clearance = SphereClearance(checker)
    q = panda.lower + torch.rand(500, panda.dof, generator=torch.Generator().manual_seed(1)) * (
        panda.upper - panda.lower
    )
    d = clearance(q)
    assert d.shape == (500, clearance.num_constraints)
    ok = (d > 0).all(1)
    valid = checker.is_valid(q)
    # equal up to the slack: a positive clearance is valid, valid ones clear all but 10 µm
    assert bool((valid | ~ok).all())
    near = (checker.distance(q) - 0.01).abs() < 1e-4
    assert bool((ok == valid)[~near].all())
    assert 0.03 < float(valid.float().mean()) < 0.97


def _check_sound(checker, space, q0, q1, certifier, fine=0.002):
    valid, decided = certifier(q0, q1)
    assert bool(decided.all())
    dense = checker.is_motion_valid(q0, q1, resolution=fine)
    # never accepts a motion the dense check finds in collision
    assert not bool((valid & ~dense).any())
    # and the certified motions keep their clearance between the dense states too
    t = torch.linspace(0, 1, 301, dtype=q0.dtype, device=q0.device)
    cq0, cq1 = q0[valid], q1[valid]
    e = cq0.shape[0]
    states = space.interpolate(
        cq0[:, None].expand(e, 301, -1), cq1[:, None].expand(e, 301, -1), t[None].expand(e, -1)
    )
    assert bool((checker.distance(states.reshape(-1, q0.shape[1])) > checker.margin).all())
    return valid, dense


def test_certify_is_sound_and_useful_for_the_panda(panda, device):
    robot = panda.to(device)
    checker = tp.CollisionChecker(robot, _panda_world(device), margin=0.005)
    space = space_from_robot(robot)
    certifier = MotionCertifier.for_checker(checker, space)
    assert certifier is not None
    q0, q1 = _random_motions(robot, space, 240, 1.6, seed=5, checker=checker)
    assert q0.shape[0] > 60
    valid, dense = _check_sound(checker, space, q0, q1, certifier)
    assert valid.device == q0.device
    # useful: most motions the dense check passes are certified, and some are blocked
    assert float(valid.sum()) >= 0.8 * float(dense.sum())
    assert int((~dense).sum()) >= 5


def test_certify_free_and_blocked_motions(panda):
    checker = tp.CollisionChecker(panda, _panda_world())
    space = space_from_robot(panda)
    certifier = MotionCertifier.for_checker(checker, space)
    q0, q1 = _random_motions(panda, space, 200, 1.0, seed=9, checker=checker)
    t = torch.linspace(0, 1, 201)
    e = q0.shape[0]
    states = space.interpolate(
        q0[:, None].expand(e, 201, -1), q1[:, None].expand(e, 201, -1), t[None].expand(e, -1)
    )
    d = checker.distance(states.reshape(-1, panda.dof)).reshape(e, 201)
    clear = d.amin(1) > 0.005  # clearly free: 5 mm from contact all the way (self pairs too)
    through = (d < -0.005).any(1)  # through an obstacle (or the arm itself) by 5 mm
    assert int(clear.sum()) >= 10 and int(through.sum()) >= 5
    valid, decided = certifier(q0, q1)
    assert bool(decided.all())
    assert bool(valid[clear].all())
    assert not bool(valid[through].any())


def test_certify_groups_give_up_together(panda):
    checker = tp.CollisionChecker(panda, _panda_world())
    space = space_from_robot(panda)
    certifier = MotionCertifier.for_checker(checker, space)
    q0, q1 = _random_motions(panda, space, 60, 1.0, seed=7, checker=checker)
    alone, _ = certifier(q0, q1)
    group = torch.zeros(q0.shape[0], dtype=torch.int64)
    valid, decided = certifier(q0, q1, group=group)
    assert bool((valid <= alone).all())  # grouped never certifies more
    if not bool(alone.all()):  # one group with a blocked motion: something left undecided
        assert not bool(decided.all()) or bool((decided & ~valid).any())
    stats = {}
    certify_motions(space, certifier.clearance, certifier.bound, q0, q1, stats=stats, max_rounds=48)
    assert stats["states"] >= 2 * q0.shape[0]


def test_certify_free_flyer_among_boxes():
    robot = _free_flyer()
    boxes = torch.tensor(
        [
            [0.0, 0.0, 0.0, 0, 0, 0, 1, 0.6, 0.6, 0.6],
            [1.2, 0.6, -0.4, 0, 0, 0.38, 0.92, 0.4, 1.5, 0.4],
        ]
    )
    checker = tp.CollisionChecker(robot, tp.World(cuboids=boxes))
    space = space_from_robot(robot)
    certifier = MotionCertifier.for_checker(checker, space)
    assert certifier is not None
    q0 = space.sample(torch.arange(400), seed=1)
    q0 = q0[checker.is_valid(q0)][:120]
    g = torch.Generator().manual_seed(2)
    q1 = q0.clone()
    q1[:, :3] += 0.7 * torch.randn(q0.shape[0], 3, generator=g)
    q1[:, 3:] = space.sample(torch.arange(120) + 1000, seed=3)[: q0.shape[0], 3:]
    q1[:, :3] = q1[:, :3].clamp(-2, 2)
    keep = checker.is_valid(q1)
    q0, q1 = q0[keep], q1[keep]
    valid, decided = certifier(q0, q1)
    assert bool(decided.all())
    # the free flyer moves on the SE(3) geodesic: check that path densely, not straight Euler
    t = torch.linspace(0, 1, 801)
    e = q0.shape[0]
    states = space.interpolate(
        q0[:, None].expand(e, 801, -1), q1[:, None].expand(e, 801, -1), t[None].expand(e, -1)
    )
    dense = checker.is_valid(states.reshape(-1, 6)).reshape(e, 801).all(1)
    assert not bool((valid & ~dense).any())
    assert float(valid.sum()) >= 0.8 * float(dense.sum()) and int((~dense).sum()) >= 3


def test_certify_stacked_worlds(panda):
    w0 = _panda_world()
    w1 = tp.World(spheres=torch.tensor([[0.3, 0.0, 0.5, 0.2]]))
    stacked = tp.CollisionChecker(panda, tp.World.stack([w0, w1]))
    space = space_from_robot(panda)
    certifier = MotionCertifier.for_checker(stacked, space)
    assert certifier is not None
    q0, q1 = _random_motions(panda, space, 60, 0.8, seed=11)
    problem = torch.arange(q0.shape[0]) % 2
    valid, _ = certifier(q0, q1, problem=problem)
    for p, world in enumerate((w0, w1)):
        single = MotionCertifier.for_checker(tp.CollisionChecker(panda, world), space)
        sel = problem == p
        expect, _ = single(q0[sel], q1[sel])
        assert torch.equal(valid[sel], expect)


def test_world_lipschitz_of_a_field():
    import trimesh

    box = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
    world = tp.World(meshes=[box], grid_resolution=0.02)
    kappa = world_lipschitz(world)
    assert 1.0 < kappa < 10.0  # from the grid: node differences up to ~2 cells near the shell
    assert world_lipschitz(_panda_world()) == 1.0
    # the field's lookups really are kappa-Lipschitz along random segments
    g = torch.Generator().manual_seed(0)
    p = torch.rand(2000, 3, generator=g) * 0.8 - 0.4
    dp = torch.randn(2000, 3, generator=g) * 1e-3
    d0 = world.distance(p)
    d1 = world.distance(p + dp)
    assert bool(((d1 - d0).abs() <= kappa * dp.norm(dim=-1) + 1e-6).all())


def test_certifier_bad_input(panda):
    from torchplan.errors import InputError

    checker = tp.CollisionChecker(panda, _panda_world())
    with pytest.raises(InputError, match="no motion bound"):
        MotionCertifier(checker, BoxSpace([0.0] * 3, [1.0] * 3))


def test_certify_reads_the_device_once_per_round(panda):
    from torchplan._sync import count_syncs

    checker = tp.CollisionChecker(panda, _panda_world())
    space = space_from_robot(panda)
    certifier = MotionCertifier.for_checker(checker, space)
    q0, q1 = _random_motions(panda, space, 200, 1.0, seed=9, checker=checker)
    group = torch.arange(q0.shape[0]) // 4  # paths of four motions
    reference = certifier(q0, q1, group=group)
    stats = {}
    with count_syncs() as counts:
        valid, decided = certifier(q0, q1, group=group, num_groups=int(group[-1]) + 1, stats=stats)
    assert torch.equal(valid, reference[0]) and torch.equal(decided, reference[1])
    assert stats["certify_rounds"] >= 3 and bool((~decided).any())  # groups given up
    # the clearances (the collision checker's own reads) aside: one read per round, one last
    own = [s for s in counts.sites if s.startswith("torchplan/planners/certify.py")]
    assert len(own) <= stats["certify_rounds"] + 1, own
