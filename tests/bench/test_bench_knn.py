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


def test_bench_knn_data_kinds_and_methods(tmp_path, capsys):
    """--data runs every kind beside uniform, --methods picks the methods, every row carries
    its ratios to the references present and the machine records its vector extensions."""
    code = bench_knn.main(
        [
            "--quick", "--sections", "main", "--sizes", "3000x5", "--data",
            "clustered,anisotropic,manifold", "--methods", "lsh,brute,ckdtree", "--no-memory",
            "--out", str(tmp_path),
        ]
    )  # fmt: skip
    assert code == 0
    results = json.loads((tmp_path / "knn_quick.json").read_text())
    rows = results["main"]
    assert {(r["data"], r["method"]) for r in rows} == {
        (d, m)
        for d in ("clustered", "anisotropic", "manifold")
        for m in ("lsh", "brute", "ckdtree")
    }
    for r in rows:
        assert r["runs"] == 1 and r["x_ckdtree"] > 0  # one round: worst is that round
        assert r["x_ckdtree_worst"] == pytest.approx(r["x_ckdtree"])
        if r["method"] in ("brute", "ckdtree"):
            assert r["recall"] == 1.0
    assert isinstance(results["machine"]["cpu_flags"], list)
    assert "clustered" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        bench_knn.main(["--sections", "main", "--data", "spiral"])
    assert exc.value.code == 2 and "--data" in capsys.readouterr().err


def test_data_generators():
    pts = bench_knn.make_points("clustered", 4000, 7)
    assert pts.shape == (4000, 7) and pts.dtype == torch.float32
    ani = bench_knn.make_points("anisotropic", 4000, 7)
    spread = ani.amax(0) - ani.amin(0)
    assert 80 < float(spread[0] / spread[-1]) < 120
    man = bench_knn.make_points("manifold", 4000, 14)
    assert torch.linalg.matrix_rank(man - man.mean(0)) == 14  # embedded, not a flat subspace
    assert torch.equal(bench_knn.make_points("uniform", 100, 3), bench_knn.uniform_points(100, 3))
    assert torch.equal(pts, bench_knn.make_points("clustered", 4000, 7))  # seeded
