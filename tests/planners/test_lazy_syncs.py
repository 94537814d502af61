"""Host syncs of a lazy-PRM search round, counted on the CPU."""

from __future__ import annotations

import pytest
import torch

from torchplan._sync import count_syncs
from torchplan.planners import PRM, PRMConfig, lazy

from .problems import unit_square, wall_validity


def _round_syncs(monkeypatch, num_samples: int) -> list[int]:
    rounds = []
    search_round = lazy.Queries.search_round

    def counted(self, *args, **kwargs):
        with count_syncs() as counts:
            out = search_round(self, *args, **kwargs)
        rounds.append(counts.syncs)
        return out

    monkeypatch.setattr(lazy.Queries, "search_round", counted)
    config = PRMConfig(knn="exact", num_samples=num_samples, lazy=True, seed=0)
    prm = PRM(wall_validity(gap=0.04, margin=0.005), config, space=unit_square())
    assert bool(prm.plan(torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.55])).success)
    monkeypatch.undo()
    return rounds


@pytest.mark.xfail(
    strict=True,
    reason="a search round syncs hundreds of times, growing with the roadmap: max 1033 "
    "syncs per round at 1000 samples, 1242 at 10000 (per-path checks and graph sweeps)",
)
def test_lazy_search_round_syncs_are_constant(monkeypatch):
    small, large = _round_syncs(monkeypatch, 1000), _round_syncs(monkeypatch, 10_000)
    assert small and large
    assert max(small + large) <= 16, f"1000 samples: {small}; 10000 samples: {large}"
