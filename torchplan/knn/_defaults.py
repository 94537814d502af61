"""Data-dependent defaults of an LSH index: the scale and intrinsic dimension of the data, and
the rules that set the number of hashes, the bucket width and the tiling from them.

The build estimates the median distance to the k-th neighbour and the intrinsic dimension from a
sample (:func:`estimate_scale`); the bucket width is a factor of that distance, so one factor
suits data of any scale, and the hashes and tiles follow the intrinsic dimension rather than the
number of columns (SE(3) configurations in 12 columns have dimension 6). :func:`exact_knn` is the
brute force of these estimates and of the build's recall estimate.
"""

from __future__ import annotations

import torch

from torchplan.knn._exact import exact_topk
from torchplan.knn._select import BLOCK_BYTES

__all__ = [
    "PROBE_STEPS",
    "default_num_hashes",
    "default_tiling",
    "default_width_factor",
    "estimate_scale",
    "exact_knn",
]

PROBE_STEPS = (32, 40, 48, 64)  # probe counts LSHConfig(num_probes=None) tries, fewest first


def default_num_hashes(dim: int) -> int:
    """M for data of (intrinsic) dimension D: D up to 6, 6 at 7, then 5.

    Fewer hashes than dimensions leave cells unbounded along some directions, more make cells
    too small to hold the neighbours. At D = 7 one fewer (prism cells, searched along their
    axis) is best; above, with the wide tiles and windows of ``default_tiling``, larger cells
    in fewer directions find the neighbours faster.
    """
    return max(1, dim if dim <= 6 else (6 if dim == 7 else 5))


def default_width_factor(intrinsic_dim: float, num_hashes: int | None = None) -> float:
    """W / (k-th neighbour distance): 2.5; 2.2 from intrinsic dimension 7 up, where the wide
    tiles of ``default_tiling`` reach neighbours across many cells; 1.7 where it rounds to 8 or
    more and ``num_hashes`` is the five of ``default_num_hashes`` there (None: taken to be so),
    cells unbounded in more directions being made narrower."""
    if round(intrinsic_dim) >= 8 and num_hashes in (None, 5):
        return 1.7
    return 2.2 if intrinsic_dim >= 7.0 else 2.5


def default_tiling(intrinsic_dim: float) -> tuple[int, int]:
    """(tile size, bucket budget) for data of this intrinsic dimension: (96, 128), or
    (384, 256) from 7 up, where a query's neighbours lie in many cells and the wider union of
    a large tile is what finds them."""
    return (384, 256) if intrinsic_dim >= 7.0 else (96, 128)


def estimate_scale(
    x: torch.Tensor, k: int, *, seed: int = 0, sample: int = 256, with_sample: bool = False
) -> tuple[float, float] | tuple[float, float, torch.Tensor]:
    """Median distance to the k-th nearest neighbour and the intrinsic dimension, from a sample.

    For large N the neighbours are searched in a random subset of m points and the j-th
    neighbour there stands for the k-th of all N (j = k m / N, rounded, at least 1), scaled by
    the ratio of the two medians: the j-th neighbour's ball holds about j - 1/3 points in
    volume (the median of a Gamma(j) law), so its radius is scaled by
    ((k - 1/3) m / ((j - 1/3) N)) ** (1 / dimension); unscaled, the radius would be short of
    the k-th distance. The intrinsic dimension is the maximum-likelihood estimate of Levina &
    Bickel (2004) over the sample's nearest neighbours (averaged as MacKay & Ghahramani
    suggest): data on a 6-dimensional manifold embedded in 12 dimensions, like SE(3)
    configurations, reads as 6. With ``with_sample`` the sampled points' (unscaled) distances
    come third: how they spread tells whether one bucket width suits the data.
    """
    n = x.shape[0]
    if n <= 2:
        if with_sample:
            return 1.0, float(x.shape[1]), x.new_zeros(0)
        return 1.0, float(x.shape[1])
    gen = torch.Generator().manual_seed(seed + 7919)
    order = torch.randperm(n, generator=gen).to(x.device)
    m = min(n, 65536)
    if m == n:
        j = min(k, n - 1)
        qs = x[order[: min(sample, n)]]
        jj = min(max(j, 10), n - 1)
        near = exact_knn(x, qs, jj, order[: qs.shape[0]])
    else:
        j = max(1, round(k * m / n))
        base = x[order[:m]]
        qs = x[order[m : m + sample]]
        jj = min(max(j, 10), m)
        near = exact_knn(base, qs, jj)
    d = near[:, j - 1]
    d = d[torch.isfinite(d)]
    r = float(d.median()) if d.numel() else 0.0
    # Levina-Bickel: 1 / d_i = mean over l < K of log(r_K / r_l), K = jj neighbours
    ok = torch.isfinite(near).all(1) & (near[:, 0] > 0)
    if bool(ok.any()) and near.shape[1] > 2:
        logs = torch.log(near[ok, -1:] / near[ok, :-1]).mean(1)
        dim = float(1.0 / logs.mean().clamp(min=1e-6))
    else:
        dim = float(x.shape[1])
    dim = min(dim, float(x.shape[1]))
    if r <= 0.0:  # duplicated points: fall back on the spread of the data
        spread = float((x.amax(0) - x.amin(0)).norm())
        r = spread / max(1.0, n ** (1.0 / max(1, x.shape[1]))) if spread > 0 else 1.0
    elif m < n:
        ratio = _gamma_median(k) * m / (_gamma_median(j) * n)
        r *= ratio ** (1.0 / max(dim, 1.0))
    return (r, dim, d) if with_sample else (r, dim)


def _gamma_median(a: float) -> float:
    """Median of a Gamma(a, 1) law (a >= 1), to within 1%: a - 1/3 + 8 / (405 a)."""
    return a - 1.0 / 3.0 + 8.0 / (405.0 * a)


def exact_knn(
    x: torch.Tensor,
    q: torch.Tensor,
    k: int,
    self_ids: torch.Tensor | None = None,
) -> torch.Tensor:
    """(Q, k) exact distances, ascending, from each query to its k nearest points of ``x``
    (at least k of them), query ``i`` not counting point ``self_ids[i]`` (itself).

    The brute force of every build's estimates: :func:`~torchplan.knn._exact.exact_topk`,
    which proves each row exact (the recall estimate is measured against the data as they are,
    not against a ranking that shares the search's rounding).
    """
    return exact_topk(x, q, k, self_ids, chunk_bytes=BLOCK_BYTES)[0].sqrt_()
