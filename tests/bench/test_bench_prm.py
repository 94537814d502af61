"""``torchplan bench prm``: argument checks and the OMPL adapter (when OMPL is installed)."""

from __future__ import annotations

import pytest

from torchplan.cli import main as cli


def test_bench_prm_bad_input(capsys):
    assert cli(["bench", "prm", "--sections", "everything"]) == 2
    assert "--sections" in capsys.readouterr().err
    assert cli(["bench", "prm", "--scaling", "ten"]) == 2
    assert "--scaling" in capsys.readouterr().err


def test_bench_ompl_adapter_plans_with_our_checker():
    """OMPL's PRM, driven through torchplan's validity, finds a path that our check accepts (up
    to grazing by under a millimetre: it checks motions at the planner's resolution too)."""
    pytest.importorskip("ompl")
    import torch

    import torchplan as tp
    from torchplan.bench.prm import OMPLPlanner

    problem = tp.scenes.random_disc_world(40, num_queries=1, seed=5)
    planner = OMPLPlanner(problem, k=15, seed=0)
    start, goal = problem.start[0], problem.goal[0]
    q = torch.stack([start, goal])
    state = planner._from_q(q[0])
    assert planner._to_q(state) == pytest.approx(q[0].tolist())
    out = planner.solve(start, goal, time_limit=10.0)
    assert out["success"], out
    path = out["path"]
    assert torch.allclose(path[0], start) and torch.allclose(path[-1], goal)
    assert problem.path_is_valid(path) or problem.path_clearance(path) > -1e-3
    assert planner.state_checks > 0 and planner.motion_checks > 0
