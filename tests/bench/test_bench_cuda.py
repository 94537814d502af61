"""``torchplan bench cuda`` runs end to end at toy sizes on the CPU and refuses without CUDA."""

from __future__ import annotations

import json

import pytest
import torch

from torchplan.bench import cuda as bench_cuda


def test_bench_cuda_small_on_cpu(tmp_path, shared):
    out = tmp_path / "cuda.json"
    code = bench_cuda.main(
        ["--device", "cpu", "--small", "--repeat", "1", "--env-seconds", "0.05", "--out", str(out)]
    )
    report = json.loads(out.read_text())
    sections = report["sections"]
    assert code == 0, sections
    assert set(sections) == {"knn", "is_valid", "mbm", "env"}
    knn = sections["knn"]
    assert knn["points"] == 3000 and knn["lsh_s"] > 0 and 0.5 <= knn["lsh_recall"] <= 1.0
    assert sections["is_valid"]["configurations"] == 2000 and sections["is_valid"]["per_s"] > 0
    assert sections["mbm"]["problems"] == 2
    assert [r["num_envs"] for r in sections["env"]] == [4, 16] * 3
    assert all(r["steps_per_s"] > 0 and r["peak_mb"] is None for r in sections["env"])
    assert "cuda_tests" not in report


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message without CUDA")
def test_bench_cuda_without_cuda_says_so(tmp_path, capsys):
    code = bench_cuda.main(["--out", str(tmp_path / "x.json")])
    assert code == 2
    assert "no CUDA device" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
