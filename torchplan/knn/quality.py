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
        recall: mean fraction of the k true neighbours found (recall@k).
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
    r0 = exact.dists[:, -1:]
    tol = r0 * rtol + torch.finfo(d.dtype).tiny
    common = (valid & (d <= r0 + tol)).sum(1).clamp(max=k)
    histogram = torch.bincount(common, minlength=k + 1)
    complete = valid.all(1) & torch.isfinite(r0[:, 0]) & (r0[:, 0] > 0)
    if bool(complete.any()):
        rmax = (d[complete, -1] / r0[complete, 0]).mean().item()
        rmin = (d[complete, 0] / r0[complete, 0]).mean().item()
    else:
        rmax = rmin = float("nan")
    return KNNQuality(
        recall=common.double().mean().item() / k if q else float("nan"),
        rmax_ratio=rmax,
        rmin_ratio=rmin,
        common=common,
        histogram=histogram,
        incomplete=(~valid.all(1)).double().mean().item() if q else 0.0,
    )
