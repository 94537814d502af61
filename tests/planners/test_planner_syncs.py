"""Host syncs of lazy-PRM search rounds, counted on the CPU (each would stall a GPU stream)."""

from __future__ import annotations

import torch

from torchplan._sync import count_syncs
from torchplan.planners import PRM, BoxSpace, PRMConfig
from torchplan.planners import graph as graph_module
from torchplan.planners import lazy as lazy_module

from .problems import discs_validity, random_discs

STARTS = torch.tensor([[0.05, 0.05], [0.05, 0.95], [0.5, 0.02], [0.02, 0.5]])
GOALS = torch.tensor([[0.95, 0.95], [0.95, 0.05], [0.5, 0.98], [0.98, 0.5]])


def test_a_lazy_search_syncs_once_per_sweep_and_a_bounded_number_per_iteration(monkeypatch):
    centres, radii = random_discs(60, seed=3, radius=(0.03, 0.07))
    space = BoxSpace([0.0, 0.0], [1.0, 1.0], resolution=0.005)
    cfg = PRMConfig(knn="exact", num_samples=400, seed=0, time_limit=None, search="frontier")
    prm = PRM(discs_validity(centres, radii), cfg, space=space)
    prm.build()
    counts = {"round": 0, "run": 0, "sweeps": 0}
    counter = count_syncs()

    def counted(cls, name, key):
        original = getattr(cls, name)

        def wrapper(self, *args, **kwargs):
            before, sweeps = seen.syncs, getattr(self, "sweeps", 0)
            out = original(self, *args, **kwargs)
            counts[key] += seen.syncs - before
            if key == "run":
                counts["sweeps"] += self.sweeps - sweeps
            return out

        monkeypatch.setattr(cls, name, wrapper)

    counted(lazy_module.Queries, "search_round", "round")
    counted(graph_module.GraphSearch, "run", "run")
    with counter as seen:
        result = prm.plan(STARTS, GOALS)
    iterations = result.info["lazy_iterations"]
    assert bool(result.success.all()) and iterations >= 5 and counts["sweeps"] >= 3 * iterations
    # a sweep reads back one mask (the vertices it expands); the end of a search one more
    assert counts["run"] <= counts["sweeps"] + iterations
    # the rest of an iteration: path extraction, checks and repairs, independent of sweeps
    assert counts["round"] - counts["run"] <= 40 * iterations
