"""Exact k-nearest neighbours by chunked brute force: the oracle every fast structure is held to.

The metric is the weighted l2 distance ``||λ ⊙ (x - y)||`` of the paper (``weights`` = λ; all
ones when omitted).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from torchplan.errors import (
    InputError,
    check_device,
    check_finite,
    check_positive_int,
    check_tensor,
    describe,
)

__all__ = ["KNNResult", "knn_brute"]


class KNNResult(NamedTuple):
    """k nearest neighbours of Q queries, nearest first.

    ``idx[q, j]`` is the row (in the indexed ``points``) of the j-th nearest neighbour of query
    ``q`` and ``dists[q, j]`` its distance (not squared). Where fewer than k neighbours were found,
    the row is padded at its end with ``idx = -1`` and ``dists = inf``.

    Attributes:
        dists: (Q, k) float, the dtype of the points.
        idx: (Q, k) int64.
    """

    dists: torch.Tensor
    idx: torch.Tensor

    def to(self, device: torch.device | str) -> KNNResult:
        return KNNResult(self.dists.to(device), self.idx.to(device))


def check_points(points: object, name: str) -> torch.Tensor:
    """Validate an (N, D) floating, finite point set with N >= 1 and D >= 1."""
    check_tensor(points, name, shape=("N", "D"), floating=True)
    assert isinstance(points, torch.Tensor)
    if points.shape[0] == 0 or points.shape[1] == 0:
        raise InputError(f"{name}: expected a non-empty (N, D) point set, got {describe(points)}")
    return check_finite(points, name)


def check_queries(queries: object, name: str, points: torch.Tensor) -> torch.Tensor:
    """Validate (Q, D) queries against (N, D) points: same D, dtype and device; Q may be 0."""
    check_tensor(queries, name, shape=("Q", points.shape[1]), floating=True)
    assert isinstance(queries, torch.Tensor)
    check_device(queries, name, points.device)
    if queries.dtype != points.dtype:
        raise InputError(
            f"{name}: expected dtype {points.dtype} like the points, got {describe(queries)}"
        )
    return check_finite(queries, name)


def check_weights(weights: object, name: str, points: torch.Tensor) -> torch.Tensor | None:
    """Validate per-dimension metric weights λ: (D,), positive and finite; None means all ones."""
    if weights is None:
        return None
    if not isinstance(weights, torch.Tensor):
        weights = torch.as_tensor(weights, dtype=points.dtype, device=points.device)
    check_tensor(weights, name, shape=(points.shape[1],), floating=True)
    check_finite(weights, name)
    if not bool((weights > 0).all()):
        raise InputError(f"{name}: expected positive weights, got {weights.tolist()}")
    return weights.to(device=points.device, dtype=points.dtype)


def empty_result(q: int, k: int, like: torch.Tensor) -> KNNResult:
    """A result of q rows holding no neighbours (all padding)."""
    return KNNResult(
        torch.full((q, k), float("inf"), dtype=like.dtype, device=like.device),
        torch.full((q, k), -1, dtype=torch.int64, device=like.device),
    )


def exact_distances(queries: torch.Tensor, points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Distances from each query (Q, D) to its candidates ``points[idx]`` (Q, C); inf where -1."""
    cand = points[idx.clamp(min=0)]
    dist = (cand - queries[:, None, :]).square_().sum(-1).sqrt_()
    return dist.masked_fill_(idx < 0, float("inf"))


def knn_brute(
    points: torch.Tensor,
    k: int,
    queries: torch.Tensor | None = None,
    *,
    weights: torch.Tensor | None = None,
    chunk_bytes: int = 1 << 28,
) -> KNNResult:
    """Exact k nearest neighbours by brute force, in chunks of queries.

    Args:
        points: (N, D) floating points to search.
        k: number of neighbours. With ``queries=None``, ``1 <= k < N``; with queries, rows beyond
            N are padded (idx -1, dist inf).
        queries: (Q, D) query points, or None for the neighbours of every point among the others
            (each point itself excluded, by index: an identical copy of it still counts).
        weights: (D,) positive metric weights λ, or None.
        chunk_bytes: budget for one chunk's (rows x N) distance block.

    Returns:
        KNNResult with (Q, k) (or (N, k)) dists and idx, nearest first.

    Candidates are selected with a matrix product (fast, slightly inexact for nearly equal
    distances), then the best ``k + 8`` are re-ranked by exactly computed distances.
    """
    points = check_points(points, "knn_brute(points)")
    n = points.shape[0]
    self_query = queries is None
    k = check_positive_int(k, "knn_brute(k)", upper=n - 1 if self_query else None)
    if not self_query:
        queries = check_queries(queries, "knn_brute(queries)", points)
    w = check_weights(weights, "knn_brute(weights)", points)
    x = points if w is None else points * w
    qx = x if self_query else (queries if w is None else queries * w)
    q_count = qx.shape[0]
    if q_count == 0:
        return empty_result(0, k, points)

    take = min(k + 8 + (1 if self_query else 0), n)
    x_sq = x.square().sum(1)
    rows = max(1, chunk_bytes // (n * x.element_size() * 2))
    out_d, out_i = [], []
    for start in range(0, q_count, rows):
        q = qx[start : start + rows]
        block = torch.addmm(x_sq[None, :], q, x.T, alpha=-2.0)
        if self_query:
            ar = torch.arange(q.shape[0], device=q.device)
            block[ar, ar + start] = float("inf")
        _, cand = torch.topk(block, take, dim=1, largest=False, sorted=False)
        if self_query:
            cand = cand.masked_fill(cand == (ar + start)[:, None], -1)
        dist = exact_distances(q, x, cand)
        kk = min(k, take)
        best_d, pos = torch.topk(dist, kk, dim=1, largest=False, sorted=True)
        best_i = cand.gather(1, pos).masked_fill_(torch.isinf(best_d), -1)
        out_d.append(best_d)
        out_i.append(best_i)
    dists, idx = torch.cat(out_d), torch.cat(out_i)
    if idx.shape[1] < k:  # fewer points than k: pad
        pad = empty_result(q_count, k - idx.shape[1], points)
        dists, idx = torch.cat([dists, pad.dists], 1), torch.cat([idx, pad.idx], 1)
    return KNNResult(dists, idx)
