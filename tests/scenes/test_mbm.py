"""MotionBenchMaker problems: listing, loading for the built-in Panda, planning end to end."""

from __future__ import annotations

import pytest
import torch

import torchplan as tp
from torchplan.scenes import ProblemError, load_mbm, mbm_problems


@pytest.fixture(scope="module")
def entries(shared):
    return mbm_problems(shared / "data" / "mbm" / "panda")


def test_lists_the_shared_problems(entries):
    assert len(entries) == 350
    assert len({e.scenario for e in entries}) == 7
    assert entries[0].name == "bookshelf_small_panda/0001"
    assert all(e.scene.is_file() and e.request.is_file() for e in entries)
    assert [e.index for e in entries[:3]] == [1, 2, 3]


def test_scenario_filter(entries, shared):
    root = shared / "data" / "mbm" / "panda"
    boxes = mbm_problems(root, scenarios=["box"])
    assert len(boxes) == 50 and {e.scenario for e in boxes} == {"box_panda"}
    with pytest.raises(ProblemError, match="no problems for"):
        mbm_problems(root, scenarios=["kitchen"])


@pytest.mark.parametrize(
    "name", ["box_panda/0001", "table_pick_panda/0002", "bookshelf_tall_panda/0003"]
)
def test_load(entries, name):
    entry = next(e for e in entries if e.name == name)
    problem = load_mbm(entry.scene, entry.request)
    assert problem.name == name
    assert problem.dof == 7 and problem.robot.dof == 7
    assert problem.start.shape == (7,) and problem.goal.shape == (7,)
    assert problem.world.cuboids.shape[-2] + problem.world.cylinders.shape[-2] > 0
    assert problem.is_valid(torch.stack([problem.start, problem.goal])).all()
    assert problem.config_space().contains(torch.stack([problem.start, problem.goal])).all()
    # start from the request file, in the robot's joint order
    assert problem.start.tolist() == pytest.approx([0, -0.785, 0, -2.356, 0, 1.571, 0.785])


def test_plan_three_problems_end_to_end(entries):
    """A small MotionBenchMaker sample in CI: solved, and every path valid at a finer resolution
    (densified to a quarter of the planner's resolution, then ``checker.is_motion_valid``)."""
    from torchplan.planners.certify import MotionCertifier

    # bookshelf_small 1: its resolution-checked path grazes a shelf between checked states
    names = [
        "box_panda/0001",
        "bookshelf_thin_panda/0001",
        "table_pick_panda/0001",
        "bookshelf_small_panda/0001",
    ]
    config = tp.PRMConfig(seed=0, time_limit=60)
    for name in names:
        problem = next(e for e in entries if e.name == name).load()
        prm = problem.prm(config)
        result = prm.plan(problem.start, problem.goal)
        assert bool(result.success), f"{name}: {result.messages}"
        assert result.info["certified"] is True, name
        path = result.paths()[0]
        assert torch.allclose(path[0], problem.start) and torch.allclose(path[-1], problem.goal)
        assert problem.path_is_valid(path), name
        checker = problem.checker()
        # at 4x finer than the planner's resolution, and certified segment by segment
        fine = (prm.config.resolution or prm.space.resolution) / 4
        assert checker.is_motion_valid(path[:-1], path[1:], resolution=fine).all(), name
        assert checker.is_motion_valid(path[:-1], path[1:], resolution=0.001).all(), name
        # an independent proof (a finer tolerance: a piece of a certified motion may pass
        # closer than the default 1 mm, which a fresh certificate would call too close)
        proof = MotionCertifier.for_checker(checker, prm.space, tolerance=1e-4)
        certified, _ = proof(path[:-1], path[1:])
        assert bool(certified.all()), name


def test_bad_files(tmp_path, entries):
    with pytest.raises(ProblemError, match="no such file"):
        load_mbm(tmp_path / "scene0001.yaml", entries[0].request)
    bad = tmp_path / "scene0001.yaml"
    bad.write_text("world: [1, 2\n")
    with pytest.raises(ProblemError):
        load_mbm(bad, entries[0].request)
    request = tmp_path / "request0001.yaml"
    request.write_text("start_state: {}\n")
    with pytest.raises(ProblemError, match="start_state"):
        load_mbm(entries[0].scene, request)
    with pytest.raises(ProblemError, match="no such folder"):
        mbm_problems(tmp_path / "nothing")


def test_missing_shared_data_says_what_to_set(monkeypatch, tmp_path):
    import torchplan._paths as paths

    monkeypatch.setenv("TORCHPLAN_SHARED", str(tmp_path / "nowhere"))
    monkeypatch.setattr(paths, "shared_dir", lambda required=False: _missing(required))
    with pytest.raises(ProblemError, match="TORCHPLAN_SHARED"):
        mbm_problems()
    with pytest.raises(ProblemError, match="TORCHPLAN_SHARED"):
        tp.scenes.load("box/1")
    with pytest.raises(ProblemError, match="TORCHPLAN_SHARED"):
        tp.scenes.load("ompl2d")


def _missing(required: bool):
    if required:
        raise FileNotFoundError("shared data not found; set TORCHPLAN_SHARED to the folder")
    return None


def test_load_by_name(entries):
    assert tp.scenes.load("box/1").name == "box_panda/0001"
    assert tp.scenes.load("box_panda/0002").name == "box_panda/0002"
    assert tp.scenes.load(str(entries[0].scene)).name == entries[0].name
    with pytest.raises(ProblemError, match="no problem 99"):
        tp.scenes.load("box/99")
