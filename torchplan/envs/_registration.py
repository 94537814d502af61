"""The Gymnasium registration of the torchplan environments, done by ``import torchplan.envs``.

Registration is explicit (importing ``torchplan`` alone leaves Gymnasium's registry untouched);
entry points are strings, so it imports nothing beyond Gymnasium: the environments' modules (and
torch) load when an environment is made.
"""

from __future__ import annotations

from typing import NamedTuple


class _Entry(NamedTuple):
    single: str
    vector: str
    max_episode_steps: int  # the longest episode of any level; each level truncates its own


ENVIRONMENTS: dict[str, _Entry] = {
    "torchplan/PandaReach-v0": _Entry("PandaReachEnv", "PandaReachVectorEnv", 250),
    "torchplan/Maze2D-v0": _Entry("Maze2DEnv", "Maze2DVectorEnv", 250),
    "torchplan/PianoMover-v0": _Entry("PianoMoverEnv", "PianoMoverVectorEnv", 400),
}


def register_environments() -> None:
    """Register every id in :data:`ENVIRONMENTS` that Gymnasium does not know yet."""
    from gymnasium.envs.registration import register, registry

    for env_id, entry in ENVIRONMENTS.items():
        if env_id not in registry:
            register(
                id=env_id,
                entry_point=f"torchplan.envs._single:{entry.single}",
                vector_entry_point=f"torchplan.envs._vector:{entry.vector}",
                max_episode_steps=entry.max_episode_steps,
            )
