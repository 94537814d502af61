"""Every example runs in its fast mode and reports what it promises."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(autouse=True)
def _examples_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))  # as when run as scripts: _common importable


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _png(path: Path) -> bool:
    return path.is_file() and path.read_bytes()[:4] == b"\x89PNG" and path.stat().st_size > 5000


def test_knn_example_fast(capsys):
    out = load("01_knn").main(["--fast", "--device", "cpu"])
    assert out["recall"] >= 0.9 and out["query_recall"] >= 0.9
    assert "recall@15" in capsys.readouterr().out


def test_example_piano_fast(tmp_path):
    out = load("02_plan_piano").main(
        ["--fast", "--device", "cpu", "--out", str(tmp_path / "piano.png")]
    )
    assert out["solved"] and out["valid"] and out["back_solved"]
    assert out["reloaded_milestones"] == out["milestones"]
    assert _png(Path(out["picture"]))


def test_example_panda_fast(tmp_path, shared):
    out = load("03_plan_panda_mbm").main(
        ["--fast", "--device", "cpu", "--out", str(tmp_path / "panda.png")]
    )
    assert all(r["solved"] and r["valid"] for r in out["rows"])
    assert all(out["batch_solved"]) and all(out["batch_valid"])
    assert _png(Path(out["picture"]))


def _check(out: dict, text: str) -> None:
    assert {"trained", "random", "expert"} <= set(out)
    assert all(0.0 <= out[k] <= 1.0 for k in ("trained", "random", "expert"))
    assert out["expert"] >= 0.9  # the planner's path reaches the goal
    assert "success over" in text


@pytest.mark.parametrize("name", ["10_ppo_maze2d", "11_ppo_panda_reach"])
def test_ppo_examples_fast(name, capsys):
    pytest.importorskip("stable_baselines3")
    out = load(name).main(["--fast", "--threads", "0"])
    _check(out, capsys.readouterr().out)


def test_clone_example_fast(capsys):
    out = load("12_clone_expert").main(["--fast", "--threads", "0"])
    _check(out, capsys.readouterr().out)
    assert out["loss"] >= 0.0
