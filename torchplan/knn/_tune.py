"""The search behind ``LSHConfig.auto``: LSH parameters for a target recall, measured on a
sample of the data.

The bucket width is expressed relative to the k-th neighbour distance (``width_factor``), which
LSHIndex estimates per data set, so parameters tuned on a random subset carry over to the whole
set: the cells hold about the same number of neighbours. Not quite where M is below the data's
intrinsic dimension D: a cell is then unbounded along D - M directions and holds
(N / sample)^((D - M) / D) times more points at full size, so the chosen window budget grows by
that factor (and candidates whose cells would more than double are skipped). For each
candidate (hashes, width, probes, tile size) one index with a few tables is built on the subset,
``all_knn`` is scored against the exact answer after every table, and the fastest configuration
whose recall clears the target (with a small margin) wins. Recall does not always carry over
from the subset to the whole set, so the winner is then built once on all the points and its
recall estimated as ``LSHIndex`` does at build time; short of the target, it takes more probes,
then more tables, until the estimate reaches it.

The search is handed the config and index classes (``LSHConfig.auto`` passes its own), so this
module sits below ``lsh.py`` and uses only the index's public API: ``all_knn_by_tables``,
``estimate_recall``, ``recall_sample`` and ``num_probes``.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any, TypeVar

import torch

from torchplan.errors import InputError, check_positive_int
from torchplan.knn._defaults import default_num_hashes, estimate_scale
from torchplan.knn.brute import check_points, check_weights, knn_brute
from torchplan.knn.quality import knn_quality

__all__ = ["auto_config", "meet_at_full_size", "window_budget"]

C = TypeVar("C")

_SAMPLE_BUDGET = 128  # the window budget of every candidate on the tuning subset
# (probes, tile size) of the candidates, in the order tried: tiles of 96 before 32 at equal
# probes, and tiles of 384 with fewer probes for the high dimensions that favour them
_SCHEMES = ((64, 96), (48, 384), (32, 96), (32, 384), (64, 32), (128, 32), (32, 16), (0, 32))
_MORE_PROBES = (1.25, 1.5, 2.0)  # probe counts tried at full size, relative to the tuned one


def window_budget(num_hashes: int, intrinsic_dim: float, scale_up: float) -> int | None:
    """The bucket budget at full size for a configuration tuned on a sample ``scale_up`` times
    smaller: the sample's budget times the growth of a cell's occupancy, or None where that
    growth exceeds 2 (such cells would be scanned in ever smaller parts as N grows)."""
    grow = scale_up ** max(0.0, (intrinsic_dim - num_hashes) / intrinsic_dim)
    if grow > 2.0:
        return None
    return math.ceil(_SAMPLE_BUDGET * grow / 16) * 16


def auto_config(
    config_type: type[C],
    index_type: Callable[..., Any],
    points: torch.Tensor,
    k: int = 15,
    target_recall: float = 0.95,
    *,
    weights: torch.Tensor | None = None,
    sample: int = 20_000,
    time_budget: float = 60.0,
    margin: float = 0.01,
    seed: int = 0,
) -> C:
    """A ``config_type`` (LSHConfig) reaching ``target_recall`` at recall@k on data like
    ``points``, the fastest found; indexes are built as ``index_type(points, config,
    weights=...)`` (LSHIndex).

    Args:
        points: (N, D) the data (or a representative sample of it).
        k: neighbours per query the index will be asked for.
        target_recall: in (0, 1).
        weights: (D,) metric weights, as they will be passed to LSHIndex.
        sample: points of the tuning subset.
        time_budget: seconds of tuning; the best configuration found by then is returned.
        margin: recall demanded above the target on the subset.
    Returns:
        A config with ``k_hint = k`` (if no candidate reaches the target within the budget,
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
    _, intrinsic = estimate_scale(sub if w is None else sub * w, k, seed=seed)
    scale_up = n / sub.shape[0]
    m0 = default_num_hashes(dim)
    hashes = sorted({max(2, m0 - 2), m0, min(12, m0 + 2)})
    widths = (2.0, 2.5, 3.0, 4.0)
    start = time.perf_counter()
    best: tuple[float, float, C] | None = None  # (time, -recall, config)
    fallback: tuple[float, C] | None = None
    for (probes, tile), m, wf in itertools.product(_SCHEMES, hashes, widths):
        if time.perf_counter() - start > time_budget and best is not None:
            break
        full_budget = window_budget(m, intrinsic, scale_up)
        if full_budget is None:
            continue
        max_tables = 4 if probes else 48
        cfg = config_type(
            num_tables=max_tables, num_hashes=m, width_factor=wf, num_probes=probes,
            tile_size=tile, bucket_budget=_SAMPLE_BUDGET, k_hint=k, seed=seed,
        )  # fmt: skip
        full = replace(cfg, bucket_budget=full_budget)
        t0 = time.perf_counter()
        index = index_type(sub, cfg, weights=w)
        build_per_table = (time.perf_counter() - t0) / max_tables
        t0 = time.perf_counter()
        for tables, res in enumerate(index.all_knn_by_tables(k), start=1):
            elapsed = time.perf_counter() - t0 + build_per_table * tables
            recall = knn_quality(res, exact).recall
            if fallback is None or recall > fallback[0]:
                fallback = (recall, replace(full, num_tables=tables))
            if best is not None and elapsed > best[0]:
                break  # already slower than the best found
            if recall >= target_recall + margin:
                best = (elapsed, -recall, replace(full, num_tables=tables))
                break
    if best is None:  # nothing reached the target on the subset: the highest recall found
        assert fallback is not None
        return fallback[1]
    return meet_at_full_size(index_type, points, best[2], target_recall, w)


def meet_at_full_size(
    index_type: Callable[..., Any],
    points: torch.Tensor,
    cfg: C,
    target_recall: float,
    weights: torch.Tensor | None,
) -> C:
    """``cfg`` with more probes or tables where, built on all ``points``, its estimated recall
    falls short of the target (one build; a few host syncs, at tuning time)."""
    index = index_type(points, cfg, weights=weights)
    if len(index) < 2:
        return cfg
    estimate = index.estimate_recall()
    more = [math.ceil(cfg.num_probes * f) for f in _MORE_PROBES] if cfg.num_probes else []
    for count in more:  # the paper's scheme (no probes) only adds tables
        if estimate >= target_recall:
            break
        index.num_probes = count
        estimate = index.estimate_recall()
    cfg = replace(cfg, num_probes=index.num_probes)
    sample = index.recall_sample()
    while estimate < target_recall and cfg.num_tables < cfg.max_tables:
        # rebuilt, so the tables are those an index of the returned config draws; its first
        # table is the same, and so are the estimate's sample and exact answer
        cfg = replace(cfg, num_tables=cfg.num_tables + 1)
        grown = index_type(points, cfg, weights=weights)
        estimate = grown.estimate_recall(sample)
    return cfg
