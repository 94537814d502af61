"""knn_brute against scipy's cKDTree and a naive reference; shapes, weights, padding, bad input."""

from __future__ import annotations

import itertools

import pytest
import torch
from scipy.spatial import cKDTree

from torchplan.errors import InputError
from torchplan.knn import knn_brute


def naive(points, queries, k, weights=None, exclude_self=False):
    w = torch.ones(points.shape[1], dtype=points.dtype) if weights is None else weights
    d = ((queries[:, None, :] - points[None, :, :]) * w).square().sum(-1).sqrt()
    if exclude_self:
        d.fill_diagonal_(float("inf"))
    return torch.sort(d, dim=1).values[:, :k]


@pytest.mark.parametrize(
    ("n", "dim", "k"), list(itertools.product([1, 7, 300], [1, 3, 14], [1, 5]))
)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_against_naive(device, n, dim, k, dtype):
    gen = torch.Generator().manual_seed(n * 31 + dim)
    pts = torch.rand(n, dim, generator=gen, dtype=dtype)
    qs = torch.rand(17, dim, generator=gen, dtype=dtype)
    res = knn_brute(pts.to(device), k, qs.to(device))
    assert res.dists.shape == (17, k) and res.idx.shape == (17, k)
    assert res.dists.dtype == dtype and res.idx.dtype == torch.int64
    assert res.dists.device.type == device.type
    ref = naive(pts, qs, k)
    kk = min(k, n)
    torch.testing.assert_close(res.dists[:, :kk].cpu(), ref[:, :kk])
    # the indices point at points at those distances
    got = (pts[res.idx[:, :kk].cpu()] - qs[:, None]).square().sum(-1).sqrt()
    torch.testing.assert_close(got, ref[:, :kk])
    if k > n:  # padding past the available points
        assert (res.idx[:, n:] == -1).all() and torch.isinf(res.dists[:, n:]).all()


def test_all_knn_matches_ckdtree(device):
    gen = torch.Generator().manual_seed(0)
    pts = torch.rand(2000, 6, generator=gen, dtype=torch.float64)
    res = knn_brute(pts.to(device), 15)
    d, i = cKDTree(pts.numpy()).query(pts.numpy(), 16)
    assert torch.equal(res.idx.cpu(), torch.from_numpy(i[:, 1:]))
    torch.testing.assert_close(res.dists.cpu(), torch.from_numpy(d[:, 1:]))


def test_weights_and_chunks():
    gen = torch.Generator().manual_seed(1)
    pts = torch.rand(500, 4, generator=gen, dtype=torch.float64)
    w = torch.tensor([1.0, 2.0, 0.5, 3.0], dtype=torch.float64)
    res = knn_brute(pts, 6, weights=w, chunk_bytes=10_000)
    torch.testing.assert_close(res.dists, naive(pts, pts, 6, w, exclude_self=True))


def test_self_excluded_by_index_not_by_position():
    pts = torch.zeros(5, 2)  # all identical: every other point is at distance 0
    res = knn_brute(pts, 4)
    for row in range(5):
        assert row not in res.idx[row].tolist()
        assert sorted(res.idx[row].tolist()) == [j for j in range(5) if j != row]
    assert (res.dists == 0).all()


def test_k_beyond_the_points_is_padded():
    """k above the points available (N - 1 for all-kNN, N with queries) gives every point,
    then padding: idx -1, dist inf."""
    pts = torch.rand(5, 2, generator=torch.Generator().manual_seed(3))
    res = knn_brute(pts, 7)
    assert res.idx.shape == (5, 7)
    assert (res.idx[:, 4:] == -1).all() and torch.isinf(res.dists[:, 4:]).all()
    assert torch.isfinite(res.dists[:, :4]).all()
    q = knn_brute(pts, 9, queries=pts[:2])
    assert (q.idx[:, 5:] == -1).all() and sorted(q.idx[0, :5].tolist()) == list(range(5))


def test_empty_queries():
    res = knn_brute(torch.rand(10, 3), 2, torch.rand(0, 3))
    assert res.idx.shape == (0, 2)


@pytest.mark.parametrize(
    ("args", "kwargs", "match"),
    [
        ((torch.rand(5),), {"k": 1}, r"shape \(N, D\)"),
        ((torch.randint(0, 5, (5, 2)),), {"k": 1}, "floating"),
        ((torch.rand(0, 2),), {"k": 1}, "non-empty"),
        ((torch.tensor([[0.0, float("nan")]] * 3),), {"k": 1}, "NaN"),
        ((torch.rand(5, 2),), {"k": 0}, "positive"),
        ((torch.rand(5, 2),), {"k": 2, "chunk_bytes": 0}, "chunk_bytes"),
        ((torch.rand(5, 2),), {"k": 2, "queries": torch.rand(3, 3)}, r"shape \(Q, 2\)"),
        ((torch.rand(5, 2),), {"k": 2, "queries": torch.rand(3, 2).double()}, "dtype"),
        ((torch.rand(5, 2),), {"k": 2, "weights": torch.tensor([1.0, -1.0])}, "positive"),
    ],
)
def test_bad_input(args, kwargs, match):
    with pytest.raises(InputError, match=match):
        knn_brute(*args, **kwargs)
