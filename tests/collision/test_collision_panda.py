"""The checker on the shared MotionBenchMaker Panda: hand-checked states, FCL, shared problems."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchplan as tp
from torchplan.collision import CheckerConfig

fcl = pytest.importorskip("fcl")

from torchplan.bench.collision import TOLERANCE, panda_robots, problem_states  # noqa: E402
from torchplan.collision.oracle import MeshOracle  # noqa: E402

F64 = torch.float64


@pytest.fixture(scope="module")
def panda(shared):
    return panda_robots(shared, ("published",))["published"].to(dtype=F64)


@pytest.fixture(scope="module")
def oracle(panda):
    return MeshOracle(panda)


def _scene(shared, scenario, index=1):
    return tp.World.from_moveit_scene(
        shared / f"data/mbm/panda/{scenario}_panda/scene{index:04d}.yaml", dtype=F64
    )


def test_hand_checked_panda_configurations(shared, panda, oracle):
    # table_pick scene 1: a table whose top is at z = 0.218 m, spanning y from about 0.1 to 2
    world = _scene(shared, "table_pick")
    _, start, goal = problem_states(shared, "table_pick", 1, panda.joint_names)
    q = torch.tensor(
        [
            [0, -0.785, 0, -2.356, 0, 1.571, 0.785],  # SRDF "ready": free
            [0, 0, 0, 0, 0, 1.571, 0.785],  # SRDF "extended", straight up: free
            [0, 0, 0, -3.07, 0, 0, 0],  # elbow folded shut: forearm hits the upper arm
            [0, 0, 0, 0.2, 0, 1.571, 0.785],  # joint 4 beyond its limit 0.0873: invalid
            [0, 1.2, 0, -0.5, 0, 1.571, 0.785],  # reaching out along +x, hand at z 0.29: free
            [math.pi / 2, 1.2, 0, -0.5, 0, 1.571, 0.785],  # same, turned over the table: hits
        ],
        dtype=F64,
    )
    q = torch.cat([q, start[None], goal[None]])
    expected = [True, True, False, False, True, False, True, True]
    hand = panda.link_transforms(q)[:, panda.link_names.index("panda_hand"), :3, 3]
    assert hand[5].tolist() == pytest.approx([0.0, 0.789, 0.286], abs=2e-3)
    checker = tp.CollisionChecker(panda, world)
    assert checker.is_valid(q).tolist() == expected
    # the meshes agree on every state within the limits
    oracle.set_world(world.cuboids.numpy(), world.cylinders.numpy())
    world_hit, self_hit = oracle.check(q)
    mesh_free = ~(world_hit | self_hit)
    keep = [0, 1, 2, 4, 5, 6, 7]
    assert mesh_free[keep].tolist() == [expected[i] for i in keep]
    assert self_hit[2] and world_hit[5]
    # the folded elbow is a self-collision: invalid in an empty world too
    alone = tp.CollisionChecker(panda, tp.World(dtype=F64))
    assert not alone.is_valid(q[2:3]).item()
    assert tp.CollisionChecker(panda, tp.World(dtype=F64), self_collision=False).is_valid(q[2:3])


def _spheres_by_fcl(panda, world, q) -> np.ndarray:
    """Validity of the sphere model computed independently: FCL spheres vs FCL primitives."""
    oracle = MeshOracle.__new__(MeshOracle)
    oracle._fcl = fcl
    oracle.set_world(world.cuboids.numpy(), world.cylinders.numpy())
    spheres = panda.spheres(q).numpy()
    objects = [fcl.CollisionObject(fcl.Sphere(float(r)), fcl.Transform()) for r in spheres[0, :, 3]]
    manager = fcl.DynamicAABBTreeCollisionManager()
    manager.registerObjects(objects)
    manager.setup()
    pairs = panda.self_collision_pairs.numpy()
    valid = np.ones(len(q), bool)
    for i, s in enumerate(spheres):
        for obj, row in zip(objects, s):
            obj.setTranslation(row[:3])
        manager.update()
        data = fcl.CollisionData(request=fcl.CollisionRequest())
        oracle.world.collide(manager, data, fcl.defaultCollisionCallback)
        gap = np.linalg.norm(s[pairs[:, 0], :3] - s[pairs[:, 1], :3], axis=1)
        gap -= s[pairs[:, 0], 3] + s[pairs[:, 1], 3]
        valid[i] = not data.result.is_collision and (gap > 0).all()
    return valid


@pytest.mark.parametrize("scenario", ["bookshelf_thin", "cage"])
def test_sphere_verdicts_match_fcl_on_the_same_spheres(shared, panda, scenario):
    world = _scene(shared, scenario, 7)
    q = panda.sample(400, generator=torch.Generator().manual_seed(1))
    checker = tp.CollisionChecker(panda, world, config=CheckerConfig(broadphase_min_spheres=1))
    ours = checker.is_valid(q).numpy()
    ref = _spheres_by_fcl(panda, world, q)
    # they may differ only where the clearance is within FCL's numerical tolerance of zero
    differ = ours != ref
    assert (checker.distance(q)[torch.as_tensor(differ)].abs() < 1e-6).all()
    assert 0.1 < ours.mean() < 0.95


def test_published_spheres_against_meshes(shared, panda, oracle):
    # the published 59 spheres are not conservative: some mesh collisions slip through; they
    # rarely report a mesh-free state in collision
    world = _scene(shared, "bookshelf_tall", 3)
    q = panda.sample(300, generator=torch.Generator().manual_seed(2))
    oracle.set_world(world.cuboids.numpy(), world.cylinders.numpy())
    world_hit, self_hit = oracle.check(q)
    hit = world_hit | self_hit
    valid = tp.CollisionChecker(panda, world).is_valid(q).numpy()
    assert hit.sum() > 30
    assert (valid & hit).mean() < 0.1
    assert (~valid & ~hit).sum() / (~hit).sum() < 0.05


def test_builtin_spheres_miss_no_mesh_collision(shared, oracle):
    try:
        builtin = tp.Robot.builtin("panda").to(dtype=F64)
    except tp.errors.InputError as exc:  # the built-in model is another part's deliverable
        pytest.skip(f"Robot.builtin('panda') is not available: {exc}")
    assert builtin.joint_names == oracle.robot.joint_names
    for scenario, index in (("bookshelf_small", 2), ("table_under_pick", 4)):
        world = _scene(shared, scenario, index)
        q = oracle.robot.sample(200, generator=torch.Generator().manual_seed(index))
        valid = tp.CollisionChecker(builtin, world).is_valid(q).numpy()
        oracle.set_world(world.cuboids.numpy(), world.cylinders.numpy(), shrink=TOLERANCE)
        deep_world, _ = oracle.check(q, self_collision=False)
        assert not (valid & deep_world).any()


def test_shared_problem_sample_has_valid_starts_and_goals(shared, panda):
    for scenario in (
        "bookshelf_small",
        "bookshelf_tall",
        "bookshelf_thin",
        "box",
        "cage",
        "table_pick",
        "table_under_pick",
    ):
        for index in (1, 2, 3):
            scene, start, goal = problem_states(shared, scenario, index, panda.joint_names)
            checker = tp.CollisionChecker(panda, tp.World.from_moveit_scene(scene, dtype=F64))
            assert checker.is_valid(torch.stack([start, goal])).all(), (scenario, index)


def test_panda_float32_agrees_with_float64(shared, panda):
    world = _scene(shared, "box", 5)
    q = panda.sample(3000, generator=torch.Generator().manual_seed(3))
    c64 = tp.CollisionChecker(panda, world, config=CheckerConfig(broadphase_min_spheres=1))
    c32 = c64.to(dtype=torch.float32)
    v64, v32 = c64.is_valid(q), c32.is_valid(q.float())
    d = c64.distance(q)
    assert ((v64 != v32) <= (d.abs() < 1e-4)).all()


def test_panda_distance_gradcheck(shared, panda):
    checker = tp.CollisionChecker(panda, _scene(shared, "cage", 2))
    q = panda.sample(20, generator=torch.Generator().manual_seed(4))
    q = q[checker.distance(q).abs() > 0.02][:3].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(checker.distance, (q,), eps=1e-6, atol=1e-5)


def test_stacked_scenes_match_single_checkers(shared, panda, device):
    robot = panda.to(device=device, dtype=torch.float32)
    worlds = [_scene(shared, s, 9).to(device, torch.float32) for s in ("box", "cage", "table_pick")]
    config = CheckerConfig(broadphase_min_spheres=1, chunk_size=256)
    stacked = tp.CollisionChecker(robot, tp.World.stack(worlds), config=config)
    q = robot.sample(3 * 400, generator=torch.Generator(device=device).manual_seed(5))
    q = q.view(3, 400, -1)
    got = stacked.is_valid(q)
    assert got.device == q.device
    for i, w in enumerate(worlds):
        assert torch.equal(got[i], tp.CollisionChecker(robot, w).is_valid(q[i]))
    edges = stacked.is_motion_valid(q[:, :50], q[:, 50:100], resolution=0.1)
    for i, w in enumerate(worlds):
        single = tp.CollisionChecker(robot, w)
        assert torch.equal(edges[i], single.is_motion_valid(q[i, :50], q[i, 50:100], 0.1))
