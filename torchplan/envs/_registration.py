"""Registers the torchplan environments with Gymnasium (imported by ``import torchplan``).

Entry points are strings, so registering imports nothing beyond Gymnasium's registry: the
environments' modules (and torch) load when an environment is made.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENVIRONMENTS = {
    "torchplan/PandaReach-v0": ("PandaReachEnv", "PandaReachVectorEnv"),
    "torchplan/Maze2D-v0": ("Maze2DEnv", "Maze2DVectorEnv"),
    "torchplan/PianoMover-v0": ("PianoMoverEnv", "PianoMoverVectorEnv"),
}

for _id, (_single, _vector) in ENVIRONMENTS.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point=f"torchplan.envs._single:{_single}",
            vector_entry_point=f"torchplan.envs._vector:{_vector}",
        )
