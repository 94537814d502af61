"""LSHIndex against the exact oracle: recall, exact distances, padding, determinism, bad input."""

from __future__ import annotations

import itertools
import time

import pytest
import torch

from torchplan.errors import InputError
from torchplan.knn import KNNResult, LSHConfig, LSHIndex, knn_brute, knn_quality


def uniform(n, dim, seed=0, dtype=torch.float32):
    return torch.rand(n, dim, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def check_consistent(res: KNNResult, points, queries, k, exclude_self=False):
    """Shapes, padding and that every returned distance is the true distance to its index."""
    assert res.idx.shape == (queries.shape[0], k) and res.dists.shape == res.idx.shape
    assert res.idx.dtype == torch.int64 and res.dists.dtype == points.dtype
    valid = res.idx >= 0
    assert torch.equal(torch.isinf(res.dists), ~valid)
    d = (points[res.idx.clamp(min=0)] - queries[:, None]).square().sum(-1).sqrt()
    torch.testing.assert_close(res.dists[valid], d[valid])
    assert (res.dists[:, 1:] >= res.dists[:, :-1]).all()  # nearest first
    # distinct indices per row
    srt = torch.sort(res.idx, 1).values
    assert not ((srt[:, 1:] == srt[:, :-1]) & (srt[:, 1:] >= 0)).any()
    if exclude_self:
        assert not (res.idx == torch.arange(queries.shape[0], device=res.idx.device)[:, None]).any()


@pytest.mark.parametrize(("n", "dim"), list(itertools.product([50, 3000], [2, 7])))
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_all_knn_default_config(device, n, dim, dtype):
    pts = uniform(n, dim, dtype=dtype).to(device)
    k = 10
    res = LSHIndex(pts).all_knn(k)
    check_consistent(res, pts, pts, k, exclude_self=True)
    q = knn_quality(res, knn_brute(pts, k))
    assert q.recall >= 0.93, q.recall


def test_default_recall_7d():
    pts = uniform(20000, 7, seed=3)
    index = LSHIndex(pts)
    assert index.intrinsic_dim < 7
    assert index.bucket_width == LSHIndex(pts, LSHConfig(width_factor=2.5)).bucket_width
    res = index.all_knn(15)
    q = knn_quality(res, knn_brute(pts, 15))
    assert q.recall >= 0.95, q.recall
    assert q.rmax_ratio < 1.05


def test_default_grows_tables_for_high_dimensions():
    """Uniform 14-D data: the defaults use large tiles and windows there and reach the target
    in one table; with the low-dimensional tiling one table is not enough, and the default adds
    tables until the build-time recall estimate reaches the target. Estimates track recall."""
    pts = uniform(8000, 14, seed=4)
    exact = knn_brute(pts, 15)
    index = LSHIndex(pts)
    assert (index.tile_size, index.bucket_budget) == (384, 256)
    # five hashes and W 1.7 k-th-neighbour distances from intrinsic dimension 8 up, 2.5 below
    # 7 (test_default_recall_7d)
    assert index.num_hashes == 5 and round(index.intrinsic_dim) >= 8
    wide = LSHIndex(pts, LSHConfig(width_factor=2.5, num_tables=1)).bucket_width
    assert index.bucket_width == pytest.approx(wide * 1.7 / 2.5)
    q = knn_quality(index.all_knn(15), exact)
    assert q.recall >= 0.95 and index.estimated_recall >= 0.95, q.recall
    assert abs(q.recall - index.estimated_recall) < 0.03
    small = dict(tile_size=96, bucket_budget=128, num_hashes=10)
    grown = LSHIndex(pts, LSHConfig(**small))
    assert len(grown.tables) > 1 and grown.estimated_recall >= 0.95
    q = knn_quality(grown.all_knn(15), exact)
    assert q.recall >= 0.95, q.recall
    # the estimate leaves the reverse lists out: it tracks the recall without them
    plain = LSHIndex(pts, LSHConfig(reverse_neighbours=False, **small))
    assert plain.estimated_recall == grown.estimated_recall
    assert abs(knn_quality(plain.all_knn(15), exact).recall - grown.estimated_recall) < 0.03
    one = LSHIndex(pts, LSHConfig(num_tables=1, **small))
    assert len(one.tables) == 1 and one.estimated_recall is None
    assert knn_quality(one.all_knn(15), exact).recall < 0.95
    capped = LSHIndex(pts, LSHConfig(max_tables=1, **small))
    assert len(capped.tables) == 1 and capped.estimated_recall < 0.95


def test_estimate_recall_reuses_the_sample_of_an_index_over_the_same_points():
    """The recall sample is drawn once, holds the exact k-th neighbour distances of its points,
    and an index with more tables over the same points (the same first table, so the same
    sample) estimates the same with it as with its own, at least as high as with fewer tables.
    Samples of another k, other objects and indexes of one point are refused."""
    pts = uniform(6000, 7, seed=3)
    one = LSHIndex(pts, LSHConfig(num_tables=1, num_probes=8))
    sample = one.recall_sample()
    assert one.recall_sample() is sample and sample.k == 15
    assert sample.ids.shape == sample.kth.shape and sample.ids.unique().numel() >= 2 * 96
    ref = knn_brute(pts, 16, queries=pts[sample.ids]).dists[:, 15]  # the query itself first
    torch.testing.assert_close(sample.kth, ref)
    two = LSHIndex(pts, LSHConfig(num_tables=2, num_probes=8))
    assert torch.equal(two.recall_sample().ids, sample.ids)
    estimate = two.estimate_recall(sample)
    assert estimate == two.estimate_recall() >= one.estimate_recall()
    assert 0.0 < estimate <= 1.0
    with pytest.raises(InputError, match="RecallSample"):
        two.estimate_recall((sample.ids, sample.kth))
    five = LSHIndex(pts, LSHConfig(num_tables=1, k_hint=5)).recall_sample()
    with pytest.raises(InputError, match="k=5"):
        two.estimate_recall(five)
    with pytest.raises(InputError, match="2 indexed points"):
        LSHIndex(pts[:1], LSHConfig(num_tables=1)).estimate_recall()


def test_default_probes_are_the_fewest_that_reach_the_target():
    """num_probes=None tries 32, 40, 48 then 64 probes before adding tables: the build estimate
    of the chosen count reaches the target, that of the next smaller one does not."""
    from torchplan.knn._defaults import PROBE_STEPS as _PROBE_STEPS

    pts = uniform(20000, 7, seed=5)
    index = LSHIndex(pts)
    assert index.num_probes in _PROBE_STEPS and index.estimated_recall >= 0.95
    step = _PROBE_STEPS.index(index.num_probes)
    if step:
        fewer = LSHIndex(pts, LSHConfig(num_tables=1, num_probes=_PROBE_STEPS[step - 1]))
        assert fewer.estimate_recall() < 0.95
    q = knn_quality(index.all_knn(15), knn_brute(pts, 15))
    assert q.recall >= 0.95, q.recall
    # explicit counts are kept; with num_tables given there is no estimate and 64 probes
    assert LSHIndex(pts, LSHConfig(num_probes=16, num_tables=None)).num_probes == 16
    assert LSHIndex(pts, LSHConfig(num_tables=1)).num_probes == 64


def test_query_external(device):
    pts = uniform(4000, 5, seed=1).to(device)
    qs = uniform(300, 5, seed=2).to(device)
    index = LSHIndex(pts)
    res = index.query(qs, 8)
    check_consistent(res, pts, qs, 8)
    assert knn_quality(res, knn_brute(pts, 8, qs)).recall >= 0.93
    # queries far outside the data: nothing in their cells or probes, padded rows
    far = qs + 100.0
    res = index.query(far, 8)
    assert (res.idx == -1).all() and torch.isinf(res.dists).all()


def test_paper_mode_improves_with_tables():
    pts = uniform(6000, 6, seed=4)
    exact = knn_brute(pts, 15)
    recalls = [
        knn_quality(LSHIndex(pts, LSHConfig.paper(n, 8)).all_knn(15), exact).recall
        for n in (2, 8, 32)
    ]
    assert recalls[0] < recalls[1] < recalls[2], recalls
    multi = knn_quality(LSHIndex(pts, LSHConfig(num_tables=2)).all_knn(15), exact).recall
    assert multi > recalls[1]  # 2 tables with probes beat 8 without


def test_paper_mode_scans_only_the_own_bucket():
    pts = uniform(3000, 4, seed=5)
    index = LSHIndex(pts, LSHConfig.paper(1, 6))
    assert_own_bucket(index, index.all_knn(5))


def assert_own_bucket(index: LSHIndex, res: KNNResult):
    """Every neighbour found lies in its query's bucket of the first table."""
    t = index.tables[0]
    bucket_of = torch.empty(len(index), dtype=torch.int64)
    bucket_of[t.perm] = t.bpos
    valid = res.idx >= 0
    same = bucket_of[res.idx.clamp(min=0)] == bucket_of[:, None]
    assert same[valid].all()


def test_weighted_metric():
    pts = uniform(5000, 4, seed=6)
    w = torch.tensor([1.0, 4.0, 0.5, 2.0])
    res = LSHIndex(pts, weights=w).all_knn(10)
    check_consistent(res, pts * w, pts * w, 10, exclude_self=True)
    assert knn_quality(res, knn_brute(pts, 10, weights=w)).recall >= 0.93


def test_spherical_columns():
    gen = torch.Generator().manual_seed(7)
    trans = torch.rand(4000, 3, generator=gen)
    direction = torch.nn.functional.normalize(torch.randn(4000, 3, generator=gen), dim=1)
    pts = torch.cat([trans, 0.3 * direction], 1)
    cfg = LSHConfig(spherical=((3, 6),), num_tables=3)
    res = LSHIndex(pts, cfg).all_knn(10)
    check_consistent(res, pts, pts, 10, exclude_self=True)
    assert knn_quality(res, knn_brute(pts, 10)).recall >= 0.8


def test_deterministic_for_a_seed():
    pts = uniform(3000, 5, seed=8)
    a = LSHIndex(pts, LSHConfig(seed=1)).all_knn(7)
    b = LSHIndex(pts, LSHConfig(seed=1)).all_knn(7)
    c = LSHIndex(pts, LSHConfig(seed=2, num_tables=1, num_probes=0)).all_knn(7)
    assert torch.equal(a.idx, b.idx) and torch.equal(a.dists, b.dists)
    assert not torch.equal(a.idx, c.idx)


def test_to_device_gives_same_result(device):
    pts = uniform(2000, 4, seed=9)
    index = LSHIndex(pts)
    moved = index.to(device)
    a, b = index.all_knn(5), moved.all_knn(5)
    assert b.idx.device.type == device.type
    assert knn_quality(b.to("cpu"), a).recall == 1.0


@pytest.mark.parametrize("tile", [1, 3, 8])
def test_tile_size_keeps_results_valid(tile):
    pts = uniform(2500, 6, seed=10)
    res = LSHIndex(pts, LSHConfig(tile_size=tile)).all_knn(6)
    check_consistent(res, pts, pts, 6, exclude_self=True)
    assert knn_quality(res, knn_brute(pts, 6)).recall > 0.85


# ----------------------------------------------------------------- degenerate data


def test_all_points_identical():
    pts = torch.zeros(3000, 5)
    res = LSHIndex(pts, LSHConfig(bucket_budget=32)).all_knn(10)
    check_consistent(res, pts, pts, 10, exclude_self=True)
    assert (res.dists == 0).all()  # any 10 others are exact neighbours


def test_half_the_set_one_point():
    gen = torch.Generator().manual_seed(11)
    pts = torch.cat([torch.full((2000, 4), 0.5), torch.rand(2000, 4, generator=gen)])
    res = LSHIndex(pts).all_knn(8)
    check_consistent(res, pts, pts, 8, exclude_self=True)
    q = knn_quality(res, knn_brute(pts, 8))
    assert (res.dists[:2000] == 0).all()
    assert q.recall >= 0.9


def test_one_huge_bucket_is_bounded_and_local():
    pts = uniform(20000, 3, seed=12)
    cfg = LSHConfig.paper(1, 2, bucket_width=100.0, bucket_budget=64)
    index = LSHIndex(pts, cfg)
    assert index.stats.max_bucket[0] >= 15000  # (almost) everything in one cell
    res = index.all_knn(5)
    check_consistent(res, pts, pts, 5, exclude_self=True)
    # the scanned window is ordered along a space-filling curve: far better than random picks
    assert res.dists[:, -1].median() < 0.15


def test_padding_when_buckets_are_small():
    pts = uniform(500, 6, seed=13)
    cfg = LSHConfig.paper(1, 10, bucket_width=0.05)  # cells hold ~1 point
    res = LSHIndex(pts, cfg).all_knn(5)
    check_consistent(res, pts, pts, 5, exclude_self=True)
    assert (res.idx == -1).any()


# ----------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("points", "kwargs", "match"),
    [
        (torch.rand(10), {}, r"shape \(N, D\)"),
        (torch.randint(0, 3, (10, 2)), {}, "floating"),
        (torch.rand(0, 3), {}, "non-empty"),
        (torch.tensor([[float("inf"), 0.0]] * 4), {}, "NaN/inf"),
        (torch.rand(10, 2), {"weights": torch.tensor([1.0])}, r"shape \(2,\)"),
        (torch.rand(10, 2), {"config": LSHConfig(num_tables=0)}, "num_tables"),
        (torch.rand(10, 2), {"config": LSHConfig(target_recall=1.5)}, "target_recall"),
        (torch.rand(10, 2), {"config": LSHConfig(max_tables=0)}, "max_tables"),
        (torch.rand(10, 2), {"config": LSHConfig(bucket_width=-1.0)}, "bucket_width"),
        (torch.rand(10, 2), {"config": LSHConfig(spherical=((1, 5),))}, "spherical"),
        (torch.rand(10, 2), {"config": LSHConfig(slab_margin=-0.5)}, "slab_margin"),
        (torch.rand(10, 2), {"config": LSHConfig(slab_margin=float("nan"))}, "slab_margin"),
        (torch.rand(10, 2), {"config": LSHConfig(orthogonal=1)}, "orthogonal"),
        (torch.rand(10, 2), {"config": LSHConfig(bf16_scan=1)}, "bf16_scan"),
        (torch.rand(10, 2), {"config": LSHConfig(reverse_neighbours="yes")}, "reverse_neighbours"),
        (torch.rand(10, 2), {"config": LSHConfig(width_factor=0.0)}, "width_factor"),
        (torch.rand(10, 2), {"config": "fast"}, "LSHConfig"),
    ],
)
def test_bad_construction(points, kwargs, match):
    with pytest.raises(InputError, match=match):
        LSHIndex(points, **kwargs)


def test_bad_queries():
    index = LSHIndex(torch.rand(20, 3))
    with pytest.raises(InputError, match=r"shape \(Q, 3\)"):
        index.query(torch.rand(5, 2), 3)
    with pytest.raises(InputError, match="dtype"):
        index.query(torch.rand(5, 3, dtype=torch.float64), 3)
    with pytest.raises(InputError, match="NaN"):
        index.query(torch.full((2, 3), float("nan")), 3)
    with pytest.raises(InputError, match="positive"):
        index.query(torch.rand(5, 3), 0)
    with pytest.raises(InputError, match="positive"):
        index.all_knn(0)
    if torch.cuda.is_available():
        with pytest.raises(InputError, match="cuda"):
            index.query(torch.rand(5, 3, device="cuda"), 3)


def test_quality_of_exact_is_perfect():
    pts = uniform(500, 3, seed=14)
    exact = knn_brute(pts, 6)
    q = knn_quality(exact, exact)
    assert q.recall == 1.0 and q.rmax_ratio == pytest.approx(1.0) and q.incomplete == 0.0
    assert q.histogram.tolist() == [0] * 6 + [500]
    worse = KNNResult(exact.dists.clone(), exact.idx.clone())
    worse.idx[:, -1] = -1
    worse.dists[:, -1] = float("inf")
    q = knn_quality(worse, exact)
    assert q.recall == pytest.approx(5 / 6) and q.incomplete == 1.0


def test_multi_word_codes():
    pts = uniform(3000, 6, seed=15)
    index = LSHIndex(pts, LSHConfig(num_hashes=24, bucket_width=0.05, num_probes=8))
    assert index.tables[0].layout.num_words > 1
    res = index.all_knn(5)
    check_consistent(res, pts, pts, 5, exclude_self=True)
    # the same cells as a single-query scan, so at least as many neighbours found
    alone = LSHIndex(pts, LSHConfig(num_hashes=24, bucket_width=0.05, num_probes=8, tile_size=1))
    assert (res.idx >= 0).sum() >= (alone.all_knn(5).idx >= 0).sum()


def test_auto_config_reaches_its_target():
    """Tuned on all of a small set, the chosen configuration reaches the target there; tuned on
    a quarter of a larger one, it carries over to the whole within the tuner's margin."""
    pts = uniform(3000, 5, seed=8)
    cfg = LSHConfig.auto(pts, 10, 0.9, time_budget=3.0)
    assert isinstance(cfg, LSHConfig) and cfg.k_hint == 10 and cfg.num_tables >= 1
    res = LSHIndex(pts, cfg).all_knn(10)
    assert knn_quality(res, knn_brute(pts, 10)).recall >= 0.9
    from torchplan.knn.autotune import auto_config

    big = uniform(12000, 5, seed=9)
    cfg = auto_config(big, 10, 0.9, sample=3000, time_budget=3.0)
    res = LSHIndex(big, cfg).all_knn(10)
    assert knn_quality(res, knn_brute(big, 10)).recall >= 0.9 - 0.01


def test_auto_config_checks_its_choice_at_full_size():
    """A configuration short of the target on all the points gets more probes, then tables,
    until the build-time estimate reaches it (as a subsample-tuned one may need)."""
    from torchplan.knn._tune import meet_at_full_size

    pts = uniform(8000, 14, seed=4)
    short = LSHConfig(
        num_tables=1, num_probes=8, tile_size=96, bucket_budget=128, num_hashes=10,
        width_factor=2.5,
    )  # fmt: skip
    assert LSHIndex(pts, short).estimate_recall() < 0.95
    met = meet_at_full_size(LSHIndex, pts, short, 0.95, None)
    assert (met.num_probes, met.num_tables) > (8, 1) and met.num_probes <= 16
    index = LSHIndex(pts, met)
    assert index.estimate_recall() >= 0.95 or met.num_tables == met.max_tables
    assert knn_quality(index.all_knn(15), knn_brute(pts, 15)).recall >= 0.94
    # a configuration that already reaches the target is returned as it is
    assert meet_at_full_size(LSHIndex, pts, met, 0.95, None) == met


def test_auto_config_widens_windows_of_unbounded_cells():
    """With fewer hashes than dimensions a cell holds more points at full size than on the
    tuning sample: the window budget grows with it, and configurations whose cells would more
    than double in occupancy are not considered."""
    from torchplan.knn.autotune import window_budget

    base = 128  # the budget of every candidate on the tuning sample
    assert window_budget(8, 7.0, 10.0) == base  # bounded cells: same occupancy at any N
    assert window_budget(7, 7.0, 50.0) == base
    grown = window_budget(6, 7.0, 8.0)  # 8 ** (1 / 7) = 1.35 times the points per cell
    assert grown == 176 and grown % 16 == 0
    assert window_budget(4, 7.0, 10.0) is None  # 10 ** (3 / 7) = 2.7
    assert window_budget(4, 7.0, 1.0) == base  # tuned on all of the data


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((uniform(100, 3), 10, 1.0), "target_recall"),
        ((uniform(100, 3), 100, 0.9), "k"),
        ((torch.zeros(0, 3), 5, 0.9), "points"),
    ],
)
def test_auto_config_bad_input(args, match):
    with pytest.raises(InputError, match=match):
        LSHConfig.auto(*args)


def spy_mm(monkeypatch) -> list:
    """Count torch.mm calls (the row slices' products) for the rest of a test."""
    calls, mm = [], torch.mm
    monkeypatch.setattr(torch, "mm", lambda *a, **kw: calls.append(1) or mm(*a, **kw))
    return calls


@pytest.mark.parametrize("dim", [3, 14])
def test_wide_tiles_in_row_slices_match_one_block(device, dim, monkeypatch):
    """A tile whose distance block overflows the slice budget is reduced in row slices and
    its best groups measured exactly: the same neighbours as one block."""
    import torchplan.knn._select as select
    import torchplan.knn.lsh as lsh

    pts = uniform(6000, dim, seed=11).to(device)
    cfg = LSHConfig(bf16_scan=False)  # the float path (bfloat16: test_bf16_scan_...)
    monkeypatch.setattr(lsh, "_SLICE_ABOVE", 1 << 60)  # never sliced
    whole = LSHIndex(pts, cfg).all_knn(10)
    monkeypatch.setattr(lsh, "_SLICE_ABOVE", 1 << 14)
    monkeypatch.setattr(select, "_SLICE_BYTES", 1 << 14)  # a few rows per slice
    calls = spy_mm(monkeypatch)
    sliced = LSHIndex(pts, cfg).all_knn(10)
    assert calls  # the sliced path ran
    check_consistent(sliced, pts, pts, 10, exclude_self=True)
    same = (torch.sort(sliced.idx, 1).values == torch.sort(whole.idx, 1).values).float().mean()
    assert same > 0.995, same
    exact = knn_brute(pts, 10)
    assert knn_quality(sliced, exact).recall >= knn_quality(whole, exact).recall - 0.002


def test_paper_mode_in_row_slices_scans_only_the_own_bucket(monkeypatch):
    import torchplan.knn._select as select
    import torchplan.knn.lsh as lsh

    pts = uniform(3000, 4, seed=5)
    index = LSHIndex(pts, LSHConfig.paper(1, 2, k_hint=5))  # few hashes: wide buckets
    monkeypatch.setattr(lsh, "_SLICE_ABOVE", 1 << 60)  # never sliced
    whole = index.all_knn(5)
    monkeypatch.setattr(lsh, "_SLICE_ABOVE", 1 << 12)
    monkeypatch.setattr(select, "_SLICE_BYTES", 1 << 12)
    calls = spy_mm(monkeypatch)
    res = index.all_knn(5)
    assert calls  # the sliced path ran
    check_consistent(res, pts, pts, 5, exclude_self=True)
    assert_own_bucket(index, res)
    assert torch.equal(res.idx >= 0, whole.idx >= 0)
    assert (torch.sort(res.idx, 1).values == torch.sort(whole.idx, 1).values).float().mean() > 0.995


def test_paper_mode_draws_gaussian_directions_the_defaults_orthogonal():
    """The paper's scheme keeps its Gaussian directions; the defaults' are orthogonal, of
    length √D."""
    pts = uniform(4000, 6, seed=21)
    assert LSHConfig.paper(4, 6).orthogonal is False
    assert LSHConfig.paper(4, 6, orthogonal=True).orthogonal is True
    gauss = LSHIndex(pts, LSHConfig.paper(4, 6)).tables
    orth = LSHIndex(pts, LSHConfig(num_tables=4, num_hashes=6, num_probes=0)).tables
    for t in orth:
        assert torch.allclose(t.hash.proj @ t.hash.proj.T, 6 * torch.eye(6), atol=1e-4)
    gram = gauss[0].hash.proj @ gauss[0].hash.proj.T
    assert float((gram - torch.diag(torch.diagonal(gram))).abs().max()) > 0.1


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_bf16_scan_matches_float32(device, dtype, monkeypatch):
    """Wide tiles ranked in bfloat16 (forced here, whatever the processor), their best columns
    measured exactly: exact distances, and the neighbours of the float ranking."""
    import torchplan.knn._bf16 as bf16_module
    import torchplan.knn.lsh as lsh

    pts = uniform(6000, 14, seed=12, dtype=dtype).to(device)
    monkeypatch.setattr(lsh, "_SLICE_ABOVE", 1 << 14)  # every tile is wide
    exact = knn_brute(pts, 15)
    ranked, real = [], bf16_module.bf16_queries
    for bf16 in (False, True):
        calls = []

        def spy(q, calls=calls):
            return calls.append(1) or real(q)

        monkeypatch.setattr(bf16_module, "bf16_queries", spy)
        cfg = LSHConfig(bf16_scan=bf16, reverse_neighbours=False)
        index = LSHIndex(pts, cfg)
        res = index.all_knn(15)
        assert bool(calls) == bf16 and index._bf16 == bf16
        check_consistent(res, pts, pts, 15, exclude_self=True)
        ranked.append(res)
    same = torch.sort(ranked[0].idx, 1).values == torch.sort(ranked[1].idx, 1).values
    assert same.float().mean() > 0.99, same.float().mean()
    recall = [knn_quality(r, exact).recall for r in ranked]
    assert recall[1] >= recall[0] - 0.003, recall
    # the queries of query() (points that are not indexed) go the same way
    q = uniform(500, 14, seed=13, dtype=dtype).to(device)
    res = LSHIndex(pts, LSHConfig(bf16_scan=True)).query(q, 15)
    check_consistent(res, pts, q, 15)
    assert knn_quality(res, knn_brute(pts, 15, queries=q)).recall >= 0.9


def test_bf16_scan_default_follows_processor_and_precision():
    """None ranks in bfloat16 only on a CPU with bfloat16 dot products, and only where its
    rounding is small beside the neighbour distances (not for dense low-dimensional data)."""
    from torchplan.knn._bf16 import bf16_native

    assert not bf16_native(torch.device("meta"))
    caps = torch.cpu.get_capabilities()
    native = bool(caps.get("avx512_bf16") or caps.get("amx_bf16"))
    native &= "AVX512" in torch.backends.cpu.get_cpu_capability()  # ATEN_CPU_CAPABILITY
    assert bf16_native(torch.device("cpu")) == native
    high = LSHIndex(uniform(6000, 14, seed=1))
    dense = LSHIndex(uniform(20000, 2, seed=1))
    assert high._bf16_precise and not dense._bf16_precise
    assert high._bf16 == native and not dense._bf16
    assert not LSHIndex(uniform(6000, 14, seed=1), LSHConfig(bf16_scan=False))._bf16


def test_add_reverse_against_a_dict(device):
    """Each row's k best of its own list and of the rows that list it (a dict oracle), with
    padded rows and rows listed by many."""
    from torchplan.knn._select import add_reverse

    gen = torch.Generator().manual_seed(5)
    n, k = 300, 6
    dist = torch.rand(n, n, generator=gen, dtype=torch.float64)
    dist = dist + dist.T  # symmetric, as distances are
    hub_bias = torch.zeros(n, dtype=torch.float64)
    hub_bias[:5] = -2.0  # rows 0-4 are listed by almost every row
    score = torch.rand(n, n, generator=gen, dtype=torch.float64) + hub_bias
    score.fill_diagonal_(float("inf"))
    idx = torch.topk(score, k, dim=1, largest=False).indices
    idx[::7, k - 2 :] = -1  # short rows
    d2 = torch.where(idx >= 0, dist.gather(1, idx.clamp(min=0)), float("inf"))
    best, got = add_reverse(d2.to(device), idx.to(device))
    cands: dict[int, dict[int, float]] = {i: {} for i in range(n)}
    for i in range(n):
        for j in idx[i].tolist():
            if j >= 0:
                cands[i][j] = float(dist[i, j])
                cands[j][i] = float(dist[i, j])
    order = torch.sort(best.cpu(), 1)
    got = got.cpu().gather(1, order.indices)
    for i in range(n):
        want = sorted(cands[i].items(), key=lambda kv: kv[1])[:k]
        want_ids = [j for j, _ in want] + [-1] * (k - len(want))
        assert got[i].tolist() == want_ids, i
        want_d = [d for _, d in want] + [float("inf")] * (k - len(want))
        assert order.values[i].tolist() == want_d, i


def test_reverse_neighbours_only_add():
    """The reverse lists raise recall; the paper's scheme leaves them out."""
    pts = uniform(6000, 14, seed=13)
    exact = knn_brute(pts, 15)
    on = LSHIndex(pts).all_knn(15)
    off = LSHIndex(pts, LSHConfig(reverse_neighbours=False)).all_knn(15)
    check_consistent(on, pts, pts, 15, exclude_self=True)
    assert knn_quality(on, exact).recall > knn_quality(off, exact).recall
    # each row's k-th distance can only shrink
    assert (on.dists[:, -1] <= off.dists[:, -1]).all()
    assert LSHConfig.paper(4, 6).reverse_neighbours is False


def clustered(n, dim, seed=0):
    """40 Gaussian clusters whose scales spread 15x, centres in the unit cube."""
    gen = torch.Generator().manual_seed(seed)
    centres = torch.rand(40, dim, generator=gen)
    scales = 0.004 * 15.0 ** torch.linspace(0, 1, 40)
    which = torch.randint(0, 40, (n,), generator=gen)
    return centres[which] + scales[which, None] * torch.randn(n, dim, generator=gen)


def test_density_classes_on_clustered_data():
    """Clusters of very different densities get per-region widths (one table per class), reach
    the target in one round, and the build's estimate tracks the recall it estimates (without
    reverse lists); uniform data keeps one width."""
    pts, q = clustered(8500, 7).split([8000, 500])  # queries from the same clusters
    exact = knn_brute(pts, 15)
    index = LSHIndex(pts, LSHConfig(reverse_neighbours=False))
    assert index._classes is not None and len(index._classes.present) >= 3
    assert len(index.tables) == len(index._classes.present)  # one round
    assert {t.width_scale for t in index.tables} == {2.0**c for c in index._classes.present}
    res = index.all_knn(15)
    check_consistent(res, pts, pts, 15, exclude_self=True)
    recall = knn_quality(res, exact).recall
    assert recall >= 0.95 and index.estimated_recall >= 0.95, recall
    assert abs(recall - index.estimated_recall) < 0.03
    one = LSHIndex(pts, LSHConfig(density_classes=False, num_tables=1, reverse_neighbours=False))
    assert one._classes is None
    assert knn_quality(one.all_knn(15), exact).recall < recall
    res = index.query(q, 15)
    check_consistent(res, pts, q, 15)
    assert knn_quality(res, knn_brute(pts, 15, queries=q)).recall >= 0.9
    assert LSHIndex(uniform(8000, 7), LSHConfig(num_tables=1))._classes is None
    forced = LSHIndex(uniform(8000, 7), LSHConfig(num_tables=1, density_classes=True))
    assert forced._classes is not None
    with pytest.raises(InputError, match="density_classes"):
        LSHIndex(pts, LSHConfig(density_classes="auto"))


def test_clustered_data_costs_about_what_uniform_data_costs():
    """On clustered data (densities spread 15x) the all-kNN recall against the exact oracle
    stays high, and building and querying cost a bounded multiple of the same on uniform data
    of the same size (one width alone needs many tables there)."""
    n, k = 8000, 15
    data = {"uniform": uniform(n, 7), "clustered": clustered(n, 7)}
    best = dict.fromkeys(data, float("inf"))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # timings on a shared machine: one thread, best of interleaved
    try:
        for _ in range(2):
            for name, pts in data.items():
                start = time.perf_counter()
                index = LSHIndex(pts)
                res = index.all_knn(k)
                best[name] = min(best[name], time.perf_counter() - start)
                recall = knn_quality(res, knn_brute(pts, k)).recall
                assert recall >= 0.95, (name, recall)
                assert index.estimated_recall >= 0.9, (name, index.estimated_recall)
    finally:
        torch.set_num_threads(threads)
    assert best["clustered"] <= 4.0 * best["uniform"], best
