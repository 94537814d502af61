"""The dataset example runs in its quick mode: dataset, clone and the three success rates."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_dataset_bc_example_quick(capsys, tmp_path):
    pytest.importorskip("minari")
    pytest.importorskip("h5py")
    spec = importlib.util.spec_from_file_location("ex13", EXAMPLES / "13_dataset_bc.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.main(["--quick", "--threads", "0", "--out", str(tmp_path)])
    text = capsys.readouterr().out
    assert all(0.0 <= out[k] <= 1.0 for k in ("trained", "random", "expert"))
    assert out["expert"] >= 0.9 and out["episodes"] == 32
    assert sum(out["status"].values()) == 32 and out["loss"] >= 0.0
    assert "success over 10 episodes" in text and "plan status" in text
