"""Host syncs of a lazy-PRM search round, counted on the CPU.

The rounds run with dense searches, what ``search="auto"`` picks on CUDA: frontier searches
(the CPU's choice) read the frontier back every sweep by design (see test_planner_syncs.py).
"""

from __future__ import annotations

import torch

from torchplan._sync import count_syncs
from torchplan.planners import PRM, PRMConfig, lazy

from .problems import unit_square, wall_validity


def _round_syncs(monkeypatch, num_samples: int) -> tuple[list[int], int]:
    rounds = []
    search_round = lazy.Queries.search_round

    def counted(self, *args, **kwargs):
        with count_syncs() as counts:
            out = search_round(self, *args, **kwargs)
        rounds.append(counts.syncs)
        return out

    monkeypatch.setattr(lazy.Queries, "search_round", counted)
    config = PRMConfig(knn="exact", num_samples=num_samples, lazy=True, seed=0, search="dense")
    prm = PRM(wall_validity(gap=0.04, margin=0.005), config, space=unit_square())
    result = prm.plan(torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.55]))
    assert bool(result.success)
    monkeypatch.undo()
    return rounds, result.info["lazy_iterations"]


def test_lazy_search_round_syncs_are_constant(monkeypatch):
    (small, small_it), (large, large_it) = (
        _round_syncs(monkeypatch, 1000),
        _round_syncs(monkeypatch, 10_000),
    )
    assert small and large and small_it >= 3 and large_it >= 3  # several checks per round
    assert max(small + large) <= 16, f"1000 samples: {small}; 10000 samples: {large}"
