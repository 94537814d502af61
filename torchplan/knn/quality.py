"""Quality of an approximate kNN result against the exact one, with the paper's metrics."""

from __future__ import annotations

from typing import NamedTuple

import torch

from torchplan.errors import InputError, describe
from torchplan.knn.brute import KNNResult

__all__ = ["KNNQuality", "knn_quality"]


class KNNQuality(NamedTuple):
    """How close an approximate result is to the exact one.

    Attributes:
        recall: fraction of the true neighbours found (recall@k): of the k per query, or of
            fewer where the exact result is padded.
        rmax_ratio: mean r_max / r0_max (Fig. 3 of the paper): the farthest returned neighbour
            over the true k-th neighbour distance; 1 is exact, larger is worse.
        rmin_ratio: mean r_min / r0_max: the nearest returned over the true k-th distance.
        common: (Q,) int64, per query the number of returned neighbours that are true ones.
        histogram: (k + 1,) int64, ``histogram[j]`` queries share exactly j neighbours with the
            exact result (Fig. 4).
        incomplete: fraction of queries with fewer than k neighbours returned.
    """

    recall: float
    rmax_ratio: float
    rmin_ratio: float
    common: torch.Tensor
    histogram: torch.Tensor
    incomplete: float


def knn_quality(result: KNNResult, exact: KNNResult, *, rtol: float = 1e-6) -> KNNQuality:
    """Compare ``result`` with ``exact`` (both (Q, k), from the same points and queries).

    Recall is over the exact result's neighbours: where it is padded (k beyond the points),
    over those it holds.

    A returned neighbour counts as a true one if its distance is within the true k-th
    distance (times ``1 + rtol``): for data without ties this is the index intersection of
    the paper; with duplicated points any of the equally near ones is a correct answer.
    """
    for name, r in (("result", result), ("exact", exact)):
        if not isinstance(r, tuple) or len(r) != 2:
            raise InputError(f"knn_quality({name}): expected a KNNResult, got {describe(r)}")
    if result.idx.shape != exact.idx.shape:
        raise InputError(
            f"knn_quality: result and exact must have the same shape, got "
            f"{tuple(result.idx.shape)} and {tuple(exact.idx.shape)}"
        )
    q, k = exact.idx.shape
    d = result.dists.to(exact.dists.device, exact.dists.dtype)
    valid = result.idx.to(exact.idx.device) >= 0
    # the true neighbours: the exact result's entries (fewer than k where it is padded)
    n_true = (exact.idx >= 0).sum(1)
    r0 = exact.dists.gather(1, (n_true - 1).clamp(min=0)[:, None])
    r0 = torch.where(n_true[:, None] > 0, r0, -1.0)
    tol = r0.abs() * rtol + torch.finfo(d.dtype).tiny
    common = (valid & (d <= r0 + tol)).sum(1).minimum(n_true)
    histogram = torch.bincount(common, minlength=k + 1)
    complete = valid.all(1) & torch.isfinite(r0[:, 0]) & (r0[:, 0] > 0) & (n_true == k)
    if bool(complete.any()):
        rmax = (d[complete, -1] / r0[complete, 0]).mean().item()
        rmin = (d[complete, 0] / r0[complete, 0]).mean().item()
    else:
        rmax = rmin = float("nan")
    total = int(n_true.sum())
    return KNNQuality(
        recall=int(common.sum()) / total if total else float("nan"),
        rmax_ratio=rmax,
        rmin_ratio=rmin,
        common=common,
        histogram=histogram,
        incomplete=(~valid.all(1)).double().mean().item() if q else 0.0,
    )
