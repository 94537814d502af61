"""Problem: construction checks, the helpers, path checking, the registry, pictures."""

from __future__ import annotations

import pytest
import torch

import torchplan as tp
from torchplan.planners import BoxSpace
from torchplan.scenes import Problem, ProblemError


def _wall_problem(**kwargs):
    """A point in the unit square with a wall at x = 0.5 open above y = 0.8."""

    def valid(q):
        return ~(((q[..., 0] - 0.5).abs() < 0.05) & (q[..., 1] < 0.8))

    return Problem(
        name="wall",
        start=torch.tensor([0.1, 0.1]),
        goal=torch.tensor([0.9, 0.1]),
        space=BoxSpace([0.0, 0.0], [1.0, 1.0], resolution=0.01),
        validity=valid,
        **kwargs,
    )


def test_path_is_valid_oracle():
    problem = _wall_problem()
    straight = torch.stack([problem.start, problem.goal])
    around = torch.tensor([[0.1, 0.1], [0.5, 0.9], [0.9, 0.1]])
    assert not problem.path_is_valid(straight)
    assert problem.path_is_valid(around)
    # a waypoint outside the space is invalid even where the validity function says yes
    assert not problem.path_is_valid(torch.tensor([[0.1, 0.1], [0.5, 1.5], [0.9, 0.1]]))
    with pytest.raises(ValueError, match="path"):
        problem.path_is_valid(torch.zeros(3, 5))


def test_path_is_valid_finds_a_thin_obstacle_between_states():
    """An obstacle thinner than the planner's resolution but wider than the check's."""

    def valid(q):
        return (q[..., 0] - 0.503).abs() > 0.003

    problem = Problem(
        name="thin",
        start=torch.tensor([0.0, 0.5]),
        goal=torch.tensor([1.0, 0.5]),
        space=BoxSpace([0.0, 0.0], [1.0, 1.0], resolution=0.02),
        validity=valid,
    )
    path = torch.tensor([[0.0, 0.5], [0.49, 0.5], [0.51, 0.5], [1.0, 0.5]])
    assert bool(valid(path).all())  # every waypoint is free ...
    assert not problem.path_is_valid(path)  # ... but the motion crosses the obstacle


def test_robot_problem_uses_the_checker():
    problem = tp.scenes.piano()
    assert problem.checker() is problem.checker()  # made once
    assert problem.checker(0.05) is not problem.checker()
    q = torch.stack([problem.start, problem.goal])
    assert torch.equal(problem.is_valid(q), problem.checker().is_valid(q))
    assert "piano" in repr(problem)


def test_construction_errors():
    with pytest.raises(ValueError, match="give a robot"):
        Problem(name="x", start=torch.zeros(2), goal=torch.zeros(2))
    with pytest.raises(ValueError, match="start"):
        _wall_problem().__class__(
            name="x",
            start=torch.zeros(3),
            goal=torch.zeros(2),
            space=BoxSpace([0.0, 0.0], [1.0, 1.0]),
            validity=lambda q: q[..., 0] > 0,
        )
    robot = tp.scenes.piano().robot
    with pytest.raises(ValueError, match="world"):
        Problem(name="x", start=torch.zeros(6), goal=torch.zeros(6), robot=robot)


def test_prm_plans_and_batches_queries():
    problem = _wall_problem()
    problem.start = torch.tensor([[0.1, 0.1], [0.2, 0.3]])
    problem.goal = torch.tensor([[0.9, 0.1], [0.8, 0.3]])
    assert problem.num_queries == 2
    result = problem.prm(tp.PRMConfig(num_samples=512, seed=1)).plan(problem.start, problem.goal)
    assert result.success.all()
    assert all(problem.path_is_valid(p) for p in result.paths())


def test_to_device(device):
    problem = tp.scenes.random_disc_world(20, num_queries=2, seed=0).to(device)
    assert problem.start.device.type == device.type
    assert problem.config_space().device.type == device.type
    assert problem.is_valid(problem.start).device.type == device.type
    piano = tp.scenes.piano().to(device)
    assert piano.checker().is_valid(piano.start[None]).device.type == device.type


def test_registry():
    assert set(tp.scenes.BUILTIN_PROBLEMS) == {"piano", "helicopter", "disc2d"}
    assert tp.scenes.load("disc2d", num_queries=3).num_queries == 3
    with pytest.deprecated_call():
        assert tp.scenes.get("disc2d", num_queries=3).num_queries == 3
    with pytest.raises(ProblemError, match="unknown problem"):
        tp.scenes.load("kitchen")
    with pytest.raises(ValueError):  # a ProblemError is a ValueError
        tp.scenes.load("no/such/scene0001.yaml")


def test_plot_2d_and_3d(tmp_path):
    problem = _wall_problem()
    around = torch.tensor([[0.1, 0.1], [0.5, 0.9], [0.9, 0.1]])
    out = tp.scenes.plot_path(problem, around, tmp_path / "wall.png")
    assert out.stat().st_size > 5000 and out.read_bytes()[:4] == b"\x89PNG"
    piano = tp.scenes.piano()
    path = torch.stack([piano.start, piano.start + torch.tensor([0.5, 0, 0, 0.3, 0, 0])])
    out = tp.scenes.plot_path(piano, [path], tmp_path / "sub" / "piano.png", poses=3)
    assert out.stat().st_size > 5000
    out = tp.scenes.plot_path(piano, [], tmp_path / "empty.png")  # start and goal only
    assert out.is_file()
    with pytest.raises(ValueError, match="poses"):
        tp.scenes.plot_path(piano, [path], tmp_path / "x.png", poses=1)


def test_margin_and_clearance():
    problem = tp.scenes.random_disc_world(30, num_queries=2, seed=4)
    q = torch.rand(3000, 2, generator=torch.Generator().manual_seed(2)) * 64
    plain, inflated = problem.validity_fn()(q), problem.validity_fn(0.5)(q)
    assert (inflated <= plain).all() and inflated.sum() < plain.sum()
    clear = problem.clearance(q)
    assert torch.equal(clear > 0, plain) and torch.equal(clear > 0.5, inflated)
    path = torch.stack([problem.start[0], problem.goal[0]])
    worst = problem.path_clearance(path)
    assert (worst > 0) == problem.path_is_valid(path)
    with pytest.raises(ValueError, match="margin"):
        problem.validity_fn(-0.1)
    with pytest.raises(ValueError, match="cannot be inflated"):
        _wall_problem().validity_fn(0.1)
    piano = tp.scenes.piano()
    ends = torch.stack([piano.start, piano.goal])
    assert torch.allclose(piano.clearance(ends), piano.checker().distance(ends))


def test_pictures_leave_the_matplotlib_session_alone(tmp_path):
    """Drawing switches no backend and opens no pyplot figure (a notebook's stay as they are)."""
    import subprocess
    import sys

    code = (
        "import matplotlib; matplotlib.use('svg'); import matplotlib.pyplot as plt\n"
        "import torchplan as tp\n"
        f"tp.scenes.plot_path(tp.scenes.load('disc2d', num_queries=1), [], r'{tmp_path}/a.png')\n"
        "print(matplotlib.get_backend(), len(plt.get_fignums()))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["svg", "0"]
    assert (tmp_path / "a.png").stat().st_size > 1000
