"""kNN on data far from the origin, with outliers, in huge units, with huge k: exact where it
claims to be, honest where it estimates, an InputError where it cannot answer."""

from __future__ import annotations

import pytest
import torch

from torchplan.errors import InputError
from torchplan.knn import CuckooTable, LSHConfig, LSHIndex, knn_brute, knn_quality


def unit_cube(n: int, dim: int, seed: int = 0) -> torch.Tensor:
    return torch.rand(n, dim, generator=torch.Generator().manual_seed(seed))


def oracle(points: torch.Tensor, queries: torch.Tensor, k: int, exclude_self: bool):
    """Brute force in float64 by differences: (Q, k) distances and ids."""
    d = torch.cdist(queries.double(), points.double(), compute_mode="donot_use_mm_for_euclid_dist")
    if exclude_self:
        d.fill_diagonal_(float("inf"))
    return torch.topk(d, k, dim=1, largest=False, sorted=True)


def test_brute_is_exact_far_from_the_origin():
    """2,000 float32 points at rand + 1000: distances as float64 gives them, every point its
    own nearest as a query, and all-kNN the float64 neighbours."""
    pts = unit_cube(2000, 7) + 1000
    res = knn_brute(pts, 5, queries=pts)
    ref_d, ref_i = oracle(pts, pts, 5, exclude_self=False)
    assert (res.idx[:, 0] == torch.arange(2000)).all()
    torch.testing.assert_close(res.dists.double(), ref_d, rtol=0, atol=1e-4)
    mine = knn_brute(pts, 15)
    ref_d, ref_i = oracle(pts, pts, 15, exclude_self=True)
    torch.testing.assert_close(mine.dists.double(), ref_d, rtol=0, atol=1e-4)
    assert (mine.idx == ref_i).float().mean() > 0.999


def test_brute_is_exact_with_one_outlier():
    pts = torch.cat([unit_cube(2000, 7), torch.full((1, 7), 1e8)])
    res = knn_brute(pts, 15)
    ref_d, ref_i = oracle(pts, pts, 15, exclude_self=True)
    torch.testing.assert_close(res.dists[:-1].double(), ref_d[:-1], rtol=1e-5, atol=1e-5)
    assert (res.idx[:-1] == ref_i[:-1]).float().mean() > 0.999
    torch.testing.assert_close(res.dists[-1].double(), ref_d[-1], rtol=1e-6, atol=0)


def test_lsh_with_one_outlier_finds_and_estimates_honestly():
    """One point at 1e8 beside 2,000 unit-cube points: the bulk keeps its precision and its
    cells, and the build's estimate is close to the recall measured."""
    pts = torch.cat([unit_cube(2000, 7), torch.full((1, 7), 1e8)])
    index = LSHIndex(pts)
    q = knn_quality(index.all_knn(15), knn_brute(pts, 15))
    assert q.recall >= 0.95, q.recall
    assert abs(q.recall - index.estimated_recall) < 0.03, (q.recall, index.estimated_recall)


@pytest.mark.parametrize("value", [3e38, -3e38])
def test_outliers_whose_squares_overflow_are_refused(value):
    """A float32 point at 3e38 beside unit-cube points: squared distances would overflow, so
    the index and the oracle refuse the points (naming them) rather than answer garbage."""
    pts = torch.cat([unit_cube(2000, 7), torch.full((1, 7), value)])
    with pytest.raises(InputError, match=r"LSHIndex\(points\).*float64"):
        LSHIndex(pts)
    with pytest.raises(InputError, match=r"knn_brute\(points\)"):
        knn_brute(pts, 5)
    # in float64 the same points are fine
    res = knn_brute(pts.double(), 5)
    assert torch.isfinite(res.dists).all() and (res.idx >= 0).all()


def test_queries_beyond_the_range_are_refused():
    pts = unit_cube(500, 3)
    index = LSHIndex(pts)
    far = torch.tensor([[1e30, 0.0, 0.0]])
    with pytest.raises(InputError, match=r"LSHIndex.query\(queries\)"):
        index.query(far, 3)
    with pytest.raises(InputError, match=r"knn_brute\(queries\)"):
        knn_brute(pts, 3, queries=far)
    with pytest.raises(InputError, match="NaN"):
        index.query(torch.tensor([[float("nan"), 0.0, 0.0]]), 3)


@pytest.mark.parametrize("unit", [1e20, 1e-20])
def test_huge_and_tiny_units_give_the_unit_cube_answer(unit):
    """Points times 1e20 (their squares overflow float32) or 1e-20 (they underflow): the same
    neighbours as the unit cube, distances in the points' unit."""
    base = unit_cube(3000, 7, seed=2)
    pts = base * unit
    ref = knn_brute(base, 15)
    res = knn_brute(pts, 15)
    assert (res.idx == ref.idx).float().mean() > 0.999
    torch.testing.assert_close(res.dists / unit, ref.dists, rtol=1e-5, atol=1e-6)
    index = LSHIndex(pts)
    got = index.all_knn(15)
    assert knn_quality(got, res).recall >= 0.95
    valid = got.idx >= 0
    want = (pts[got.idx.clamp(min=0)].double() - pts[:, None].double()).norm(dim=-1)
    torch.testing.assert_close(got.dists[valid].double(), want[valid], rtol=1e-5, atol=0)
    assert index.bucket_width == pytest.approx(LSHIndex(base).bucket_width * unit)


def test_huge_k_is_clamped_and_padded_quickly():
    """k far above N: every point, then padding, without a (Q, k, k) merge: N = 300 and
    k = 10**5 take seconds (the padded output's time; they took minutes and gigabytes)."""
    import time

    pts = unit_cube(300, 4)
    t0 = time.perf_counter()
    res = LSHIndex(pts, LSHConfig(num_tables=3)).all_knn(10**5)
    q = LSHIndex(pts, LSHConfig(num_tables=3)).query(pts[:7], 10**5)
    brute = knn_brute(pts, 10**5)
    assert time.perf_counter() - t0 < 30
    for r, width in ((res, 299), (q, 300), (brute, 299)):
        assert r.idx.shape[1] == 10**5
        assert (r.idx[:, width:] == -1).all() and torch.isinf(r.dists[:, width:]).all()
    assert (brute.idx[:, :299] >= 0).all()
    assert knn_quality(brute, brute).recall == 1.0  # recall over the neighbours that exist
    assert knn_quality(res, brute).recall > 0.9


def test_merge_of_large_k_matches_the_pairwise_merge():
    from torchplan.knn._select import merge

    gen = torch.Generator().manual_seed(4)
    q, k, n = 40, 90, 200
    i0 = torch.stack([torch.randperm(n, generator=gen)[:k] for _ in range(q)])
    i1 = torch.stack([torch.randperm(n, generator=gen)[:k] for _ in range(q)])
    dist = torch.rand(q, n, generator=gen)
    d0, d1 = dist.gather(1, i0), dist.gather(1, i1)
    i1[:, -5:] = -1
    d1[:, -5:] = float("inf")
    best, idx = merge(d0, i0, d1, i1, k)
    for row in range(q):
        want = sorted(set(i0[row].tolist()) | {j for j in i1[row].tolist() if j >= 0},
                      key=lambda j: float(dist[row, j]))[:k]  # fmt: skip
        assert sorted(idx[row].tolist()) == sorted(want)
        torch.testing.assert_close(torch.sort(best[row]).values, dist[row, want])


def test_one_point_index():
    pts = torch.tensor([[0.5, 0.5]])
    res = LSHIndex(pts).all_knn(3)
    assert (res.idx == -1).all() and torch.isinf(res.dists).all()
    res = LSHIndex(pts).query(torch.tensor([[0.0, 0.0]]), 2)
    assert res.idx.tolist() == [[0, -1]]
    assert (knn_brute(pts, 2).idx == -1).all()


@pytest.mark.parametrize("size", [1e-20, 1e-30, 3e20])
def test_equal_points_with_tiny_or_huge_coordinates_give_true_distances(size):
    """Points all equal (no spread to set the unit) near tiny or huge coordinates: the unit comes
    from their magnitude, so squared distances stay normal floats (1e-20: they were subnormal,
    off by 1e-4 relative)."""
    pts = torch.full((3, 2), 0.87 * size)
    queries = pts[:1] * torch.tensor([[1.15, 1.0]])
    ref = (queries.double() - pts.double()[:1]).norm().item()
    for res in (LSHIndex(pts).query(queries, 1), knn_brute(pts, 1, queries=queries)):
        assert res.dists.item() == pytest.approx(ref, rel=1e-6, abs=0.0)


def test_empty_cuckoo_table_finds_nothing():
    table = CuckooTable.build(torch.zeros(0, dtype=torch.int64))
    assert len(table) == 0
    vals, found = table.lookup(torch.tensor([0, 1, -5]))
    assert vals.tolist() == [-1, -1, -1] and not found.any()
    vals, found = table.lookup(torch.zeros(2, 0, dtype=torch.int64))
    assert vals.shape == (2, 0) and found.shape == (2, 0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"max_rounds": 0}, "max_rounds"),
        ({"max_rounds": 2.5}, "max_rounds"),
        ({"max_rebuilds": -1}, "max_rebuilds"),
        ({"max_rebuilds": "many"}, "max_rebuilds"),
        ({"seed": 1.5}, "seed"),
        ({"load_factor": "high"}, "load_factor"),
        ({"load_factor": float("nan")}, "load_factor"),
        ({"num_subtables": 10**5}, "num_subtables"),
        ({"check_unique": "yes"}, "check_unique"),
    ],
)
def test_cuckoo_build_arguments_are_validated(kwargs, match):
    with pytest.raises(InputError, match=match):
        CuckooTable.build(torch.arange(10), **kwargs)
