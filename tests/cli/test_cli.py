"""``torchplan plan`` and ``torchplan demo`` in fast modes, the command list, bad input."""

from __future__ import annotations

import json
from pathlib import Path

from torchplan.cli import main as cli


def _png(path: Path) -> bool:
    return path.is_file() and path.read_bytes()[:4] == b"\x89PNG" and path.stat().st_size > 5000


def test_plan_disc2d(tmp_path, capsys):
    """With a margin of half the planner's resolution (0.052 m here) a point robot cannot graze
    a disc between two checked states, so every path must pass the finer, plain check."""
    out, js = tmp_path / "disc.png", tmp_path / "disc.json"
    rc = cli(
        [
            "plan",
            "disc2d",
            "--margin",
            "0.03",
            "--samples",
            "1024",
            "--out",
            str(out),
            "--json",
            str(js),
            "--no-progress",
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "solved 16/16" in text and "valid at a finer resolution: yes" in text
    assert "sampling ms" in text and "search ms" in text
    assert _png(out)
    data = json.loads(js.read_text())
    assert all(data["success"]) and all(data["valid"]) and len(data["paths"]) == 16


def test_plan_mbm_problem_file(tmp_path, capsys, shared):
    scene = shared / "data" / "mbm" / "panda" / "box_panda" / "scene0001.yaml"
    out = tmp_path / "box.png"
    rc = cli(["plan", str(scene), "--out", str(out), "--no-progress", "--seed", "1"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "solved 1/1" in text and "7 DOF" in text
    assert _png(out)


def test_plan_bad_input(capsys, tmp_path):
    assert cli(["plan", "kitchen", "--no-plot"]) == 2
    assert "unknown problem 'kitchen'" in capsys.readouterr().err
    assert cli(["plan", str(tmp_path / "scene0001.yaml"), "--no-plot"]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "circle_obstacles.txt"
    bad.write_text("1 2 x 4\n")
    assert cli(["plan", str(bad), "--no-plot"]) == 2
    assert "read_disc_obstacles" in capsys.readouterr().err
    assert cli(["plan", "disc2d", "--k", "0", "--no-plot"]) == 2
    assert "PRMConfig(k)" in capsys.readouterr().err
    assert cli(["plan", "disc2d", "--margin", "-1", "--no-plot"]) == 2
    assert "margin" in capsys.readouterr().err


def test_plan_without_shared_data(monkeypatch, capsys):
    import torchplan._paths as paths

    monkeypatch.setattr(paths, "shared_dir", lambda required=False: None)
    assert cli(["plan", "ompl2d", "--no-plot"]) == 2
    assert "TORCHPLAN_SHARED" in capsys.readouterr().err


def test_demo_fast(tmp_path, capsys):
    out, js = tmp_path / "demo.png", tmp_path / "demo.json"
    rc = cli(["demo", "--samples", "1500", "--out", str(out), "--json", str(js), "--no-progress"])
    text = capsys.readouterr().out
    assert rc == 0, text
    for word in (
        "sampling ms",
        "collision ms",
        "knn ms",
        "local plan ms",
        "search ms",
        "lazy",
        "non-lazy",
        "paper",
    ):
        assert word in text
    assert _png(out)
    rows = json.loads(js.read_text())["rows"]
    assert [r["mode"] for r in rows] == ["lazy", "non-lazy"]
    assert all(r["milestones"] > 100 for r in rows)


def test_demo_bad_input(capsys):
    assert cli(["demo", "--modes", "eager"]) == 2
    assert "--modes" in capsys.readouterr().err
    assert cli(["demo", "--samples", "0", "--no-progress"]) == 2
    assert "num_samples" in capsys.readouterr().err


def test_command_lists(capsys):
    assert cli([]) == 0 and "bench knn" in capsys.readouterr().out
    assert cli(["bench"]) == 0
    text = capsys.readouterr().out
    assert "bench prm" in text and "spherize" not in text
    assert cli(["bench", "nothing"]) == 2
    assert "unknown command" in capsys.readouterr().err
