"""The environment examples run in their fast modes and report the three success rates."""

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
