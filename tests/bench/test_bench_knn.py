"""``torchplan bench knn`` end to end in its quick mode, and its memory probe."""

from __future__ import annotations

import json

import pytest
import torch

from torchplan._report import peak_rss_mb, run_isolated
from torchplan.bench import knn as bench_knn


def test_bench_knn_quick_main(tmp_path, capsys):
    code = bench_knn.main(["--quick", "--sections", "main", "--no-memory", "--out", str(tmp_path)])
    assert code == 0
    rows = json.loads((tmp_path / "knn_quick.json").read_text())["main"]
    by = {(r["n"], r["d"], r["method"]): r for r in rows}
    for n, d in ((20_000, 7), (5_000, 14)):
        assert by[(n, d, "brute")]["recall"] == 1.0
        assert by[(n, d, "lsh")]["recall"] >= 0.95
        assert all(r["total_s"] > 0 for r in rows)
    assert "recall" in capsys.readouterr().out


def test_isolated_peak_memory_is_the_childs_own():
    """A child started from a process that holds a large buffer reports its own peak only."""
    big = torch.ones(100_000_000)  # 400 MB in the parent
    parent = peak_rss_mb()
    child = run_isolated("torchplan._report:machine_info", {})["peak_rss_mb"]
    assert parent > 400 and child < parent - 300, (parent, child)
    del big


def test_bench_knn_sizes_option(tmp_path, capsys):
    """--sizes picks the main section's cases; a malformed one is an argparse error naming it."""
    code = bench_knn.main(
        [
            "--quick",
            "--sections",
            "main",
            "--sizes",
            "3000x5",
            "--no-memory",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 0
    rows = json.loads((tmp_path / "knn_quick.json").read_text())["main"]
    assert {(r["n"], r["d"]) for r in rows} == {(3000, 5)}
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        bench_knn.main(["--sections", "main", "--sizes", "3000by5"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--sizes" in err and "3000by5" in err
    with pytest.raises(SystemExit) as exc:  # only the main section has sizes
        bench_knn.main(["--sections", "paper", "--sizes", "3000x5"])
    assert exc.value.code == 2 and "--sizes" in capsys.readouterr().err
