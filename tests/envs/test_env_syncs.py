"""Host syncs of a vector-environment step, counted on the CPU: the CUDA configuration
(``check_actions=False``, dense collision kernels) steps without reading the device, with or
without episodes ending; the batched draw of prefetched episodes is the only sync point."""

from __future__ import annotations

import itertools

import pytest
import torch

from torchplan._sync import count_syncs
from torchplan.envs._vector import Maze2DVectorEnv, PandaReachVectorEnv, PianoMoverVectorEnv

_N = 64
_PREFETCH = 8
_DEVICE_PATH = {
    Maze2DVectorEnv: {},
    PianoMoverVectorEnv: {"collision_mode": "dense"},
    PandaReachVectorEnv: {"collision_mode": "dense"},
}


def _syncs_per_step(cls, end_some: bool) -> list[int]:
    env = cls(num_envs=_N, check_actions=False, prefetch_episodes=_PREFETCH, **_DEVICE_PATH[cls])
    env.reset(seed=3)
    action = torch.zeros(_N, env.core.dof)
    counts = []
    for step in range(2 * _PREFETCH):
        if end_some:  # the first few environments reach their step limit in this step
            env.core.steps[: 4 + step] = env.core.max_steps - 1
        with count_syncs() as c:
            _, _, terminated, truncated, _ = env.step(action)
        if end_some:
            assert bool((terminated | truncated)[: 4 + step].all())
        counts.append(c.syncs)
    return counts


@pytest.mark.parametrize("end_some", [False, True], ids=["no-ending", "endings"])
@pytest.mark.parametrize("cls", list(_DEVICE_PATH), ids=lambda c: c.__name__)
def test_vector_step_syncs(cls, end_some):
    """0 syncs in a step, ended episodes or not, except in the one step of every
    ``prefetch_episodes`` that draws the next batch of episodes."""
    counts = _syncs_per_step(cls, end_some)
    drawing = [i for i, c in enumerate(counts) if c]
    assert len(drawing) <= 2 and all(b - a == _PREFETCH for a, b in itertools.pairwise(drawing))
    assert sum(c == 0 for c in counts) >= 2 * _PREFETCH - 2, counts


def test_checked_actions_cost_one_sync():
    env = Maze2DVectorEnv(num_envs=_N, prefetch_episodes=_PREFETCH)
    env.reset(seed=3)
    action = torch.zeros(_N, env.core.dof)
    counts = []
    for _ in range(_PREFETCH):
        with count_syncs() as c:
            env.step(action)
        counts.append(c.syncs)
    assert sorted(counts)[: _PREFETCH - 1] == [1] * (_PREFETCH - 1), counts
