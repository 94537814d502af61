"""Host syncs of a lazy-PRM search round, counted on the CPU.

The rounds run with dense searches, what ``search="auto"`` picks on CUDA: frontier searches
(the CPU's choice) read the frontier back every sweep by design (see test_planner_syncs.py).
"""

from __future__ import annotations

import torch

from torchplan._sync import count_syncs
from torchplan.planners import PRM, PRMConfig, lazy

from .problems import unit_square, wall_validity


def _round_syncs(monkeypatch, num_samples: int) -> tuple[list[int], list[int]]:
    """Syncs and lazy iterations of each search round of one plan."""
    rounds, iterations = [], []
    search_round = lazy.Queries.search_round

    def counted(self, *args, **kwargs):
        before = self.lazy_iterations
        with count_syncs() as counts:
            out = search_round(self, *args, **kwargs)
        rounds.append(counts.syncs)
        iterations.append(self.lazy_iterations - before)
        return out

    monkeypatch.setattr(lazy.Queries, "search_round", counted)
    config = PRMConfig(knn="exact", num_samples=num_samples, lazy=True, seed=0, search="dense")
    prm = PRM(wall_validity(gap=0.04, margin=0.005), config, space=unit_square())
    result = prm.plan(torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.55]))
    assert bool(result.success)
    monkeypatch.undo()
    return rounds, iterations


def test_lazy_search_round_syncs_are_constant(monkeypatch):
    (small, small_it), (large, large_it) = (
        _round_syncs(monkeypatch, 1000),
        _round_syncs(monkeypatch, 10_000),
    )
    assert small and large and max(small_it) >= 3 and max(large_it) >= 3  # several checks
    assert max(small + large) <= 16, f"1000 samples: {small}; 10000 samples: {large}"
    # one read per lazy iteration, and a few per round: the solved paths, the last check, and
    # the first search's blocks of sweeps doubling from 8 (three times at 10000 samples)
    extra = [s - i for s, i in zip(small + large, small_it + large_it)]
    assert max(extra) <= 5, f"syncs beyond one per iteration: {extra}"
