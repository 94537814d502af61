"""Exact k-nearest neighbours by chunked brute force: the oracle every fast structure is held to.

The metric is the weighted l2 distance ``||λ ⊙ (x - y)||`` of the paper (``weights`` = λ; all
ones when omitted).
"""

from __future__ import annotations

import os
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
from torchplan.knn._exact import exact_topk
from torchplan.knn._frame import Frame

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


def check_queries(
    queries: object, name: str, points: torch.Tensor, *, finite: bool = True
) -> torch.Tensor:
    """Validate (Q, D) queries against (N, D) points: same D, dtype and device, finite (unless
    ``finite=False``: a later check of their range sees it); Q may be 0."""
    check_tensor(queries, name, shape=("Q", points.shape[1]), floating=True)
    assert isinstance(queries, torch.Tensor)
    check_device(queries, name, points.device)
    if queries.dtype != points.dtype:
        raise InputError(
            f"{name}: expected dtype {points.dtype} like the points, got {describe(queries)}"
        )
    return check_finite(queries, name) if finite else queries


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


def check_result_size(rows: int, k: int, like: torch.Tensor, name: str) -> None:
    """InputError naming ``name`` (the k argument) where a (rows, k) result could not fit in
    the memory of ``like``'s device (padding included: k is not clamped there)."""
    need = rows * k * (8 + like.element_size())
    total = _device_memory(like.device)
    if total is not None and need > total:
        raise InputError(
            f"{name}: expected a k whose ({rows}, k) result fits in memory; k={k} needs "
            f"{need / 2**30:.3g} GiB, the device has {total / 2**30:.3g} GiB"
        )


def _device_memory(device: torch.device) -> int | None:
    """Total memory of ``device`` in bytes, None where unknown."""
    try:
        if device.type == "cuda":
            return torch.cuda.mem_get_info(device)[1]
        if device.type == "cpu":
            return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError, RuntimeError):
        return None
    return None


def pad_result(res: KNNResult, k: int) -> KNNResult:
    """``res`` (Q, k') with k' <= k, padded at its end to k columns (idx -1, dist inf)."""
    short = k - res.idx.shape[1]
    if short <= 0:
        return res
    pad = empty_result(res.idx.shape[0], short, res.dists)
    return KNNResult(torch.cat([res.dists, pad.dists], 1), torch.cat([res.idx, pad.idx], 1))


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
        k: number of neighbours (>= 1); columns beyond the points available (N, or N - 1 with
            ``queries=None``) are padded (idx -1, dist inf).
        queries: (Q, D) query points, or None for the neighbours of every point among the others
            (each point itself excluded, by index: an identical copy of it still counts).
        weights: (D,) positive metric weights λ, or None.
        chunk_bytes: budget for one chunk's (rows x N) distance block (>= 1).

    Returns:
        KNNResult with (Q, k) (or (N, k)) dists and idx, nearest first.

    Distances are measured by differences of the coordinates centred on the points' median
    (and scaled by a power of two), so they are exact to a few ulps of those centred
    coordinates wherever the data lie. Candidates are ranked with a matrix product and a
    bound of its rounding error, and each row is proven exact (rows that cannot be, such as
    ties beyond the candidates, are measured against every point): see ``_exact``. Points or
    queries so spread that their squared distances would overflow raise an InputError.
    """
    points = check_points(points, "knn_brute(points)")
    n = points.shape[0]
    self_query = queries is None
    k = check_positive_int(k, "knn_brute(k)")
    chunk_bytes = check_positive_int(chunk_bytes, "knn_brute(chunk_bytes)")
    if not self_query:
        queries = check_queries(queries, "knn_brute(queries)", points, finite=False)
    w = check_weights(weights, "knn_brute(weights)", points)
    check_result_size(n if self_query else queries.shape[0], k, points, "knn_brute(k)")
    x = points if w is None else points * w
    frame, xf = Frame.fit(x, "knn_brute(points)")
    if self_query:
        qf = xf
    else:
        qf = frame.apply(queries if w is None else queries * w, "knn_brute(queries)")
    avail = n - 1 if self_query else n
    kk = min(k, avail)
    if qf.shape[0] == 0 or kk == 0:
        return empty_result(qf.shape[0], k, points)
    own = torch.arange(n, device=points.device) if self_query else None
    d2, idx = exact_topk(xf, qf, kk, own, chunk_bytes=chunk_bytes)
    dists = (d2.sqrt() / frame.scale).to(points.dtype)
    return pad_result(KNNResult(dists, idx), k)
