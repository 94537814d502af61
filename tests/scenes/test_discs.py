"""The 2-D disc world: OMPL's files, the generated world, the exact validity, bad files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torchplan as tp
from torchplan.scenes import ProblemError, read_disc_obstacles, read_disc_queries


def test_reads_the_shared_ompl_world(shared):
    folder = shared / "data" / "ompl2d"
    discs = read_disc_obstacles(folder / "circle_obstacles.txt")
    assert discs.shape == (70, 3) and (discs[:, 2] > 0).all()
    assert discs[0].tolist() == [27.0, 15.0, 5.0]
    starts, goals = read_disc_queries(folder / "circle_queries.txt")
    assert starts.shape == goals.shape == (100, 2)
    problem = tp.scenes.disc_world(folder / "circle_obstacles.txt")  # queries found beside it
    assert problem.dof == 2 and problem.num_queries == 100
    assert problem.is_valid(problem.start).all() and problem.is_valid(problem.goal).all()
    space = problem.config_space()
    assert space.contains(problem.start).all() and space.contains(problem.goal).all()
    assert tp.scenes.load("ompl2d").num_queries == 100


def test_validity_matches_brute_force(device):
    problem = tp.scenes.random_disc_world(40, seed=3, robot_radius=0.5, device=device)
    q = torch.rand(5000, 2, generator=torch.Generator().manual_seed(0)) * 64
    ok = problem.is_valid(q.to(device)).cpu()
    discs = problem.info["discs"].cpu().double().numpy()
    d = np.linalg.norm(q.double().numpy()[:, None] - discs[None, :, :2], axis=-1) - discs[:, 2]
    expected = (d > 0.5).all(1)
    assert (ok.numpy() == expected).mean() > 0.9995  # float32 ties at the boundary only
    assert ok.device == torch.device("cpu")


def test_generated_world_deterministic_and_solvable():
    a = tp.scenes.random_disc_world(50, num_queries=4, seed=7)
    b = tp.scenes.random_disc_world(50, num_queries=4, seed=7)
    c = tp.scenes.random_disc_world(50, num_queries=4, seed=8)
    assert torch.equal(a.info["discs"], b.info["discs"]) and torch.equal(a.start, b.start)
    assert not torch.equal(a.info["discs"], c.info["discs"])
    assert a.is_valid(a.start).all() and a.is_valid(a.goal).all()
    result = a.prm(tp.PRMConfig(num_samples=1024, seed=0, time_limit=60)).plan(a.start, a.goal)
    assert result.success.all()
    assert all(a.path_is_valid(p) for p in result.paths())


def test_robot_radius_shrinks_free_space():
    point = tp.scenes.random_disc_world(60, seed=1)
    fat = tp.scenes.random_disc_world(60, seed=1, robot_radius=1.5)
    q = torch.rand(4000, 2, generator=torch.Generator().manual_seed(1)) * 64
    assert point.is_valid(q).float().mean() > fat.is_valid(q).float().mean()
    assert (fat.is_valid(q) <= point.is_valid(q)).all()


@pytest.mark.parametrize(
    "text",
    ["units: meter\n\tx\ty\tr\n1\t2\n", "1 2 3 -1\n", "1 a b c\n", "units: meter\n"],
)
def test_malformed_obstacles(tmp_path, text):
    path = tmp_path / "circle_obstacles.txt"
    path.write_text(text)
    with pytest.raises(ProblemError, match="read_disc_obstacles"):
        read_disc_obstacles(path)


@pytest.mark.parametrize("text", ["0 start: 1 2\n", "0 begin: 1 2\n0 goal: 3 4\n", "0 start: 1\n"])
def test_malformed_queries(tmp_path, text):
    path = tmp_path / "q.txt"
    path.write_text(text)
    with pytest.raises(ProblemError, match="read_disc_queries"):
        read_disc_queries(path)


def test_bad_arguments(tmp_path):
    with pytest.raises(ProblemError, match="cannot read"):
        read_disc_obstacles(tmp_path / "missing.txt")
    with pytest.raises(ValueError, match="robot_radius"):
        tp.scenes.random_disc_world(robot_radius=-1.0)
    with pytest.raises(ValueError, match="num_discs"):
        tp.scenes.random_disc_world(0)
    with pytest.raises(ValueError, match="radius_range"):
        tp.scenes.random_disc_world(radius_range=(3.0, 1.0))
