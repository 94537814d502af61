"""Datasets of planned expert episodes for learning: generate, write (Minari), load.

Needs the ``data`` extra (``pip install 'torchplan[data]'``: minari with HDF5, ray, tqdm)::

    from torchplan.data import GenerateConfig, generate, load_dataset, episode_metadata

    config = GenerateConfig("torchplan/Maze2D-v0", episodes=10_000, shards=16, seed=0)
    report = generate("datasets", config)            # Ray tasks when ray is installed
    dataset = load_dataset("datasets", config.dataset_id)   # a minari.MinariDataset
    env = dataset.recover_environment()              # the single torchplan environment
    meta = episode_metadata(dataset, [0])[0]         # scene, start, goal, plan path, status

or from the shell: ``torchplan data generate --env torchplan/Maze2D-v0 --episodes 10000
--shards 16 --out datasets``; then ``MINARI_DATASETS_PATH=datasets`` and
``minari.load_dataset("torchplan/maze2d/expert-v0")``.

Each episode is episode 0 of the environment seed ``seed + index``: its scene, start and goal
come from the environment's own generator, the environment's planner plans it (batched), and
its expert follows the path, so observations and actions are the environment's own. Failed
plans are kept, with their status.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "GenerateConfig": "torchplan.data._generate",
    "GenerateReport": "torchplan.data._generate",
    "generate": "torchplan.data._generate",
    "run_shard": "torchplan.data._generate",
    "default_dataset_id": "torchplan.data._generate",
    "EpisodeRecord": "torchplan.data._rollout",
    "expert_episodes": "torchplan.data._rollout",
    "status_name": "torchplan.data._rollout",
    "load_dataset": "torchplan.data._minari",
    "episode_metadata": "torchplan.data._minari",
    "env_spec": "torchplan.data._minari",
    "dataset_dir": "torchplan.data._minari",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'torchplan.data' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
