"""PRM with a checker whose exact mesh narrow phase frees a grasp goal the spheres reject."""

from __future__ import annotations

import pytest
import torch

import torchplan as tp
from torchplan.planners.prm_config import PlanStatus

pytest.importorskip("fcl")

from torchplan.bench.collision import panda_robots, problem_states
from torchplan.collision.oracle import MeshOracle

F64 = torch.float64


def test_goal_freed_by_meshes_is_accepted_and_never_planned_uncertified(shared):
    robots = panda_robots(shared, ("published", "builtin"))
    panda = robots["builtin"].to(dtype=F64)
    meshes = robots["published"].collision_meshes
    # a shared problem whose goal (a grasp) the built-in spheres reject and the meshes free
    scene, start, goal = problem_states(shared, "bookshelf_small", 29, panda.joint_names)
    world = tp.World.from_moveit_scene(scene, dtype=F64)
    ends = torch.stack([start, goal])
    oracle = MeshOracle(panda, meshes)
    oracle.set_world(world.cuboids.numpy(), world.cylinders.numpy())
    world_hit, self_hit = oracle.check(ends)
    assert not bool(torch.as_tensor(world_hit | self_hit).any())  # FCL: both free
    spheres = tp.CollisionChecker(panda, world)
    exact = tp.CollisionChecker(panda, world, exact="always", collision_meshes=meshes)
    assert spheres.is_valid(ends).tolist() == [True, False]
    assert exact.is_valid(ends).tolist() == [True, True]
    config = tp.PRMConfig(num_samples=64, max_samples=64, time_limit=60.0)
    plain = tp.PRM(spheres, config).plan(start, goal)
    assert int(plain.status) == PlanStatus.GOAL_IN_COLLISION
    result = tp.PRM(exact, config).plan(start, goal)
    status = int(result.status)
    assert status != PlanStatus.GOAL_IN_COLLISION  # accepted through the meshes
    # motions are certified from the spheres, which the goal is inside: no path to it
    assert status == PlanStatus.NOT_CONNECTED
    assert not bool(result.success.any())
