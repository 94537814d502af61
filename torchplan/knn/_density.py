"""Density classes: per-region bucket widths for data whose density varies across space.

One bucket width set from the median k-th-neighbour distance is too wide where the data are
dense (cells hold thousands of points, scanned a window at a time) and too narrow where they
are sparse (neighbours lie many cells away). Where the k-th-neighbour distances of sampled
points spread widely, every point takes the class of its nearest sampled point (an anchor):
``round(log2(r_anchor / r_median))``, so that class c is searched in tables of width
``W * 2**c``. Queries take their class the same way. Where the distances spread little (uniform
data, a single cluster) there are no classes and one width serves all.
"""

from __future__ import annotations

import torch

from torchplan.knn._exact import exact_topk

__all__ = ["DensityClasses", "density_classes"]

_SPREAD = 2.5  # 90% / 10% quantile ratio of the k-th distances above which classes pay
_ANCHORS = 1024  # sampled points whose k-th distance sets the classes
_MAX_CLASS = 3  # widths from W / 8 to 8 W


class DensityClasses:
    """Anchors (S, D) in the index's coordinates and their classes (S,) int64."""

    def __init__(self, anchors: torch.Tensor, anchor_class: torch.Tensor):
        self.anchors = anchors
        self.anchor_class = anchor_class
        self.present = sorted(set(anchor_class.tolist()))  # one host sync, at build time

    def of(self, x: torch.Tensor) -> torch.Tensor:
        """(Q,) class of each of the points ``x`` (Q, D): that of its nearest anchor."""
        if x.shape[0] == 0:
            return torch.zeros(0, dtype=torch.int64, device=x.device)
        nearest = exact_topk(self.anchors, x, 1, chunk_bytes=1 << 24)[1][:, 0]
        return self.anchor_class[nearest]

    def to(self, device: torch.device | str) -> DensityClasses:
        return DensityClasses(self.anchors.to(device), self.anchor_class.to(device))


def density_classes(
    x: torch.Tensor, k: int, spread_sample: torch.Tensor, *, seed: int = 0, force: bool = False
) -> DensityClasses | None:
    """The density classes of points ``x`` (N, D), or None where one width suits them: fewer
    than ``4 * _ANCHORS`` points, or (unless ``force``) the k-th-neighbour distances
    ``spread_sample`` (S,) of a sample (the scale estimate's) spread less than ``_SPREAD``
    times from their 10% to their 90% quantile."""
    n = x.shape[0]
    if n < 4 * _ANCHORS:
        return None
    if not force:
        d = spread_sample[torch.isfinite(spread_sample) & (spread_sample > 0)]
        if d.numel() < 16:
            return None
        q = torch.tensor([0.1, 0.9], dtype=torch.float64, device=d.device)
        lo, hi = torch.quantile(d.double(), q).tolist()
        if hi < _SPREAD * lo:
            return None
    gen = torch.Generator().manual_seed(seed + 6841)
    pick = torch.randperm(n, generator=gen)[:_ANCHORS].to(x.device)
    r = exact_topk(x, x[pick], min(k, n - 1), pick, chunk_bytes=1 << 26)[0][:, -1].sqrt()
    ratio = r / r.median().clamp(min=torch.finfo(r.dtype).tiny)  # duplicates: 0
    cls = torch.log2(ratio.clamp(min=1e-30)).round().clamp(-_MAX_CLASS, _MAX_CLASS)
    return DensityClasses(x[pick], cls.to(torch.int64))
