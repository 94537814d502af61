"""The exact mesh narrow phase behind the spheres, against FCL on the built-in Panda."""

from __future__ import annotations

import pytest
import torch

import torchplan as tp
from torchplan.collision import CheckerConfig
from torchplan.errors import InputError

fcl = pytest.importorskip("fcl")

from torchplan.bench.collision import panda_robots  # noqa: E402
from torchplan.collision.oracle import MeshOracle  # noqa: E402

F64 = torch.float64


@pytest.fixture(scope="module")
def robots(shared):
    r = panda_robots(shared, ("published", "builtin"))
    builtin = r["builtin"].to(dtype=F64)
    # the built-in Panda ships conservative spheres only; its links are the shared Panda's
    meshes = r["published"].collision_meshes
    return builtin, meshes, MeshOracle(builtin, meshes)


def _world(shared, scenario, index=1):
    return tp.World.from_moveit_scene(
        shared / f"data/mbm/panda/{scenario}_panda/scene{index:04d}.yaml", dtype=F64
    )


@pytest.mark.parametrize("scenario", ["table_pick", "bookshelf_small"])
def test_exact_calls_nothing_free_that_collides(shared, robots, scenario):
    panda, meshes, oracle = robots
    world = _world(shared, scenario)
    q = panda.sample(120, generator=torch.Generator().manual_seed(11))
    oracle.set_world(world.cuboids.numpy(), world.cylinders.numpy())
    world_hit, self_hit = oracle.check(q)
    hit = torch.as_tensor(world_hit | self_hit)
    spheres = tp.CollisionChecker(panda, world).is_valid(q)
    exact = tp.CollisionChecker(panda, world, exact="always", collision_meshes=meshes)
    assert exact.narrow_phase is not None
    valid = exact.is_valid(q)
    assert not bool((valid & hit).any())  # no miss
    assert not bool((spheres & ~valid).any())  # the narrow phase only ever frees
    free = ~hit
    false_spheres = int((~spheres & free).sum())
    false_exact = int((~valid & free).sum())
    assert false_spheres > 0  # the scene exercises the narrow phase
    assert false_exact <= false_spheres // 4
    # the bounded compaction (the CUDA default) goes through the same narrow phase
    bounded = tp.CollisionChecker(
        panda,
        world,
        config=CheckerConfig(compaction="bounded", chunk_size=64),
        exact="always",
        collision_meshes=meshes,
    )
    assert torch.equal(bounded.is_valid(q), valid)


def test_exact_self_collision_alone(robots):
    panda, meshes, oracle = robots
    world = tp.World(dtype=F64)
    q = panda.sample(80, generator=torch.Generator().manual_seed(5))
    q[0] = torch.tensor([0, 0, 0, -3.07, 0, 0, 0], dtype=F64)  # folded elbow: self hit
    oracle.set_world(world.cuboids.numpy(), world.cylinders.numpy())
    _, self_hit = oracle.check(q)
    self_hit = torch.as_tensor(self_hit)
    assert bool(self_hit[0])
    valid = tp.CollisionChecker(panda, world, exact="always", collision_meshes=meshes).is_valid(q)
    assert not bool((valid & self_hit).any())
    assert not bool(valid[0])


def test_modes_and_default(shared, robots):
    panda, meshes, _ = robots
    world = _world(shared, "table_pick")
    assert CheckerConfig().exact == "never"
    assert tp.CollisionChecker(panda, world).narrow_phase is None
    assert tp.CollisionChecker(panda, world, collision_meshes=meshes).narrow_phase is None
    auto = tp.CollisionChecker(panda, world, exact="auto", collision_meshes=meshes)
    assert auto.narrow_phase is not None
    # auto without meshes: the spheres decide alone; always without meshes: an error
    assert tp.CollisionChecker(panda, world, exact="auto").narrow_phase is None
    with pytest.raises(InputError, match="exact='always'"):
        tp.CollisionChecker(panda, world, exact="always")
    with pytest.raises(InputError, match="exact"):
        tp.CollisionChecker(panda, world, exact="sometimes")
    with pytest.raises(InputError, match="collision_meshes"):
        tp.CollisionChecker(panda, world, exact="always", collision_meshes=[1, 2])


def test_exact_distance_matches_fcl_near_contact(shared, robots):
    panda, meshes, oracle = robots
    world = _world(shared, "table_pick")
    q = panda.sample(40, generator=torch.Generator().manual_seed(3))
    oracle.set_world(world.cuboids.numpy(), world.cylinders.numpy())
    world_hit, self_hit = oracle.check(q)
    free = torch.as_tensor(~(world_hit | self_hit))
    checker = tp.CollisionChecker(panda, world, exact="always", collision_meshes=meshes)
    spheres = checker.distance(q)
    qq = q.clone().requires_grad_(True)
    exact = checker.distance(qq, exact=True)
    exact.sum().backward()
    assert torch.isfinite(qq.grad).all()
    exact = exact.detach()
    fcl_d = torch.as_tensor(oracle.distance(q))
    near = free & (spheres < 0.01)
    assert int(near.sum()) >= 5
    assert torch.allclose(exact[near], fcl_d[near], atol=1e-5)
    assert bool((spheres[free] <= exact[free] + 1e-9).all())  # the spheres stay a lower bound
    assert bool((exact[~free] <= 1e-9).all())  # contact: no clearance
    far = spheres >= checker.config.exact_band
    assert torch.equal(exact[far], spheres[far])


def test_inner_spheres_lie_inside_their_meshes(robots):
    import numpy as np
    import trimesh

    from torchplan.collision._meshmodel import mesh_model

    panda, meshes, _ = robots
    model = mesh_model(
        list(panda.link_names), meshes, panda.spheres_local, panda.sphere_links, 0.002
    )
    assert model.inner.shape[0] > 0
    names = list(panda.link_names)
    for k in torch.unique(model.inner_link).tolist():
        balls = model.inner[model.inner_link == k].numpy()
        mesh = meshes[names[k]]
        assert mesh.is_watertight
        # trimesh: positive inside; each ball's radius below its centre's depth
        depth = trimesh.proximity.signed_distance(mesh, balls[:, :3])
        assert np.all(depth >= balls[:, 3] - 1e-9)
        assert np.all(balls[:, 3] > 0)
