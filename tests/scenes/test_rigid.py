"""The piano and helicopter problems: construction, determinism, conservative bodies, valid and
non-trivial queries."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torchplan as tp
from torchplan.scenes._bodies import body_mesh, body_spheres, box_part, cylinder_part

MAKERS = {"piano": tp.scenes.piano, "helicopter": tp.scenes.helicopter}


@pytest.fixture(scope="module", params=sorted(MAKERS))
def problem(request):
    return MAKERS[request.param]()


def test_construction(problem):
    assert problem.dof == 6
    assert problem.robot.is_free_flyer
    assert problem.start.shape == (6,) and problem.goal.shape == (6,)
    assert problem.world.cuboids.shape[-2] > 10
    assert 20 <= problem.robot.num_spheres <= 120
    assert isinstance(problem.config_space(), tp.planners.SE3Space)


def test_deterministic(problem):
    again = MAKERS[problem.name]()
    assert torch.equal(problem.world.cuboids, again.world.cuboids)
    q = torch.stack([problem.start, problem.goal])
    assert torch.equal(problem.robot.spheres(q), again.robot.spheres(q))
    assert torch.equal(problem.start, again.start) and torch.equal(problem.goal, again.goal)


def test_start_and_goal_valid(problem):
    q = torch.stack([problem.start, problem.goal])
    assert problem.is_valid(q).all()
    assert (problem.checker().distance(q) > 0.02).all()  # not grazing anything


def test_not_trivial(problem):
    """The straight motion from start to goal collides: the problem needs planning."""
    path = torch.stack([problem.start, problem.goal])
    assert not problem.path_is_valid(path, resolution=0.2)  # coarse: enough to hit a wall
    checker = problem.checker()
    assert not checker.is_motion_valid(path[:1], path[1:], resolution=0.1).all()


def test_body_spheres_contain_the_body(problem):
    """Every surface and interior sample of every part lies inside some sphere."""
    parts = problem.info["parts"]
    spheres = body_spheres(parts)
    rng = np.random.default_rng(0)
    for part in parts:
        mesh = body_mesh([part])
        surface, _ = __import__("trimesh").sample.sample_surface(mesh, 1500, seed=1)
        lo, hi = mesh.bounds
        inner = rng.uniform(lo, hi, size=(3000, 3))
        inner = inner[mesh.contains(inner)]
        pts = np.concatenate([surface, inner])
        d = np.linalg.norm(pts[:, None] - spheres[None, :, :3], axis=-1) - spheres[None, :, 3]
        assert d.min(1).max() <= 1e-9, f"{part.kind} {part.size} not covered"


def test_doors_need_turning():
    """The piano is longer than the doors are wide and shorter than they are high."""
    problem = tp.scenes.piano()
    spheres = problem.robot.spheres(problem.start[None])[0]
    extent = (spheres[:, :3] + spheres[:, 3:]).amax(0) - (spheres[:, :3] - spheres[:, 3:]).amin(0)
    from torchplan.scenes._rigid import APARTMENT_DOOR_WIDTH

    assert float(extent[:2].max()) > APARTMENT_DOOR_WIDTH  # start yaw: side-on to the walls
    assert float(extent[:2].min()) < APARTMENT_DOOR_WIDTH


@pytest.mark.parametrize(
    "part",
    [
        box_part([0.7, 0.2, 0.05], [0.1, 0.0, 0.2], rpy=(0.3, 0.2, 0.1), tolerance=0.05),
        cylinder_part(1.2, 0.1, [0.0, 0.3, 0.0], rpy=(0.0, 1.0, 0.0), tolerance=0.04),
        cylinder_part(0.03, 0.8, [0.0, 0.0, 0.5], tolerance=0.15),
    ],
)
def test_primitive_covering(part):
    import trimesh

    spheres = body_spheres([part])
    mesh = body_mesh([part])
    surface, _ = trimesh.sample.sample_surface(mesh, 3000, seed=2)
    d = np.linalg.norm(surface[:, None] - spheres[None, :, :3], axis=-1) - spheres[None, :, 3]
    assert d.min(1).max() <= 1e-9
    # the spheres stick out by at most about the tolerance (plus the cell's half-diagonal slack)
    centre_dist = np.abs(mesh.nearest.signed_distance(spheres[:, :3]))
    assert np.all(spheres[:, 3] - centre_dist <= 3 * part.tolerance + 1e-6)
