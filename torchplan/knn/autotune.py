"""Automatic choice of the LSH parameters for a target recall, measured on a sample of the data.

:func:`auto_config` (``LSHConfig.auto``) builds candidate indexes on a random subset, scores
their all-kNN lists against the exact answer after every table, keeps the fastest that clears
the target, and checks it once on all the points (more probes, then more tables, where the
build-time recall estimate falls short). The search itself is ``torchplan.knn._tune``, which
sits below ``lsh.py`` so that ``LSHConfig.auto`` can reach it.
"""

from __future__ import annotations

import torch

from torchplan.knn._tune import auto_config as _search
from torchplan.knn._tune import window_budget
from torchplan.knn.lsh import LSHConfig, LSHIndex

__all__ = ["auto_config", "window_budget"]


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
    return _search(
        LSHConfig, LSHIndex, points, k, target_recall, weights=weights, sample=sample,
        time_budget=time_budget, margin=margin, seed=seed,
    )  # fmt: skip
