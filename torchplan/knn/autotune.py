"""Automatic choice of the LSH parameters for a target recall, measured on a sample of the data.

The bucket width is expressed relative to the k-th neighbour distance (``width_factor``), which
LSHIndex estimates per data set, so parameters tuned on a random subset carry over to the whole
set: the cells hold about the same number of neighbours. For each candidate (hashes, width,
probes, tile size) one index with a few tables is built on the subset, ``all_knn`` is scored
against the exact answer after every table, and the fastest configuration whose recall clears
the target (with a small margin) wins.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import replace

import torch

from torchplan.errors import InputError, check_positive_int
from torchplan.knn.brute import check_points, check_weights, knn_brute
from torchplan.knn.lsh import LSHConfig, LSHIndex, default_num_hashes
from torchplan.knn.quality import knn_quality

__all__ = ["auto_config"]


def auto_config(
    points: torch.Tensor,
    k: int = 15,
    target_recall: float = 0.95,
    *,
    weights: torch.Tensor | None = None,
    sample: int = 20_000,
    time_budget: float = 60.0,
    margin: float = 0.01,
    seed: int = 0,
) -> LSHConfig:
    """An LSHConfig reaching ``target_recall`` at recall@k on data like ``points``, fastest found.

    Args:
        points: (N, D) the data (or a representative sample of it).
        k: neighbours per query the index will be asked for.
        target_recall: in (0, 1).
        weights: (D,) metric weights, as they will be passed to LSHIndex.
        sample: points of the tuning subset.
        time_budget: seconds of tuning; the best configuration found by then is returned.
        margin: recall demanded above the target on the subset.
    Returns:
        An LSHConfig with ``k_hint = k`` (if no candidate reaches the target within the budget,
        the one with the highest recall).
    """
    points = check_points(points, "LSHConfig.auto(points)")
    k = check_positive_int(k, "LSHConfig.auto(k)", upper=points.shape[0] - 1)
    if not 0.0 < float(target_recall) < 1.0:
        raise InputError(f"LSHConfig.auto(target_recall): expected in (0, 1), got {target_recall}")
    w = check_weights(weights, "LSHConfig.auto(weights)", points)
    gen = torch.Generator().manual_seed(seed)
    n, dim = points.shape
    take = torch.randperm(n, generator=gen)[: min(n, sample)].to(points.device)
    sub = points[take]
    exact = knn_brute(sub, k, weights=w)
    m0 = default_num_hashes(dim)
    hashes = sorted({max(2, m0 - 2), m0, min(12, m0 + 2)})
    widths = (2.0, 2.5, 3.0, 4.0)
    # (probes, tile); tiles of 96 were measured faster than 32 at equal probes (uniform, d = 7, 14)
    schemes = [(64, 96), (64, 32), (32, 16), (128, 32), (32, 8), (16, 16), (0, 32)]
    start = time.perf_counter()
    best: tuple[float, float, LSHConfig] | None = None  # (time, -recall, config)
    fallback: tuple[float, LSHConfig] | None = None
    for (probes, tile), m, wf in itertools.product(schemes, hashes, widths):
        if time.perf_counter() - start > time_budget and best is not None:
            break
        max_tables = 4 if probes else 48
        cfg = LSHConfig(
            num_tables=max_tables, num_hashes=m, width_factor=wf, num_probes=probes,
            tile_size=tile, k_hint=k, seed=seed,
        )  # fmt: skip
        t0 = time.perf_counter()
        index = LSHIndex(sub, cfg, weights=w)
        build_per_table = (time.perf_counter() - t0) / max_tables
        t0 = time.perf_counter()
        for tables, res in enumerate(index.all_knn_by_tables(k), start=1):
            elapsed = time.perf_counter() - t0 + build_per_table * tables
            recall = knn_quality(res, exact).recall
            if fallback is None or recall > fallback[0]:
                fallback = (recall, replace(cfg, num_tables=tables))
            if best is not None and elapsed > best[0]:
                break  # already slower than the best found
            if recall >= target_recall + margin:
                best = (elapsed, -recall, replace(cfg, num_tables=tables))
                break
    if best is not None:
        return best[2]
    assert fallback is not None
    return fallback[1]
