"""The kNN example runs in its fast mode and finds the neighbours it reports."""

from __future__ import annotations

import importlib.util
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_knn_example_fast(capsys):
    out = load("01_knn").main(["--fast", "--device", "cpu"])
    assert out["recall"] >= 0.9 and out["query_recall"] >= 0.9
    assert "recall@15" in capsys.readouterr().out
