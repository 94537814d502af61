"""Episodes to and from Minari datasets (the HDF5 format), and the merge of shards into one.

A dataset lives where Minari looks for it: ``ROOT/<dataset id>/data`` (``metadata.json`` and
``main_data.hdf5``), so ``MINARI_DATASETS_PATH=ROOT`` and ``minari.load_dataset(id)`` load it
and ``dataset.recover_environment()`` makes the single environment the episodes came from.
Shards are Minari storages of their own under ``ROOT/<dataset id>/.shards`` (hidden, so Minari's
listing skips them); the merge copies their episode groups into the dataset's file in shard
order with HDF5's own copy (no decoding), renumbering them, and writes the totals.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np

from torchplan.data._extras import require

__all__ = [
    "dataset_dir",
    "env_spec",
    "episode_metadata",
    "load_dataset",
    "merge_shards",
    "new_storage",
    "write_episodes",
]

DATA_FORMAT = "hdf5"
_MAIN_FILE = "main_data.hdf5"  # Minari's HDF5 file name in a storage's directory


def dataset_dir(root: str | os.PathLike, dataset_id: str) -> Path:
    """``ROOT/<dataset id>``: the folder holding the dataset's ``data`` and its shards."""
    return Path(root).joinpath(*dataset_id.split("/"))


def env_spec(env_id: str, env_kwargs: dict) -> gym.envs.registration.EnvSpec:
    """The registered spec of ``env_id`` with ``env_kwargs``: what ``recover_environment``
    makes (the single, numpy environment on the CPU)."""
    import torchplan.envs  # noqa: F401  (registers the environments)

    spec = gym.spec(env_id)
    return dataclasses.replace(spec, kwargs={**spec.kwargs, **env_kwargs})


def new_storage(path: Path, spec):
    """An empty HDF5 Minari storage at ``path`` for episodes of the environment ``spec``."""
    require("minari", "h5py")
    from minari.dataset.minari_storage import MinariStorage

    env = gym.make(spec)
    try:
        return MinariStorage.new(
            path,
            observation_space=env.observation_space,
            action_space=env.action_space,
            env_spec=spec,
            data_format=DATA_FORMAT,
        )
    finally:
        env.close()


def write_episodes(storage, records, first_id: int) -> None:
    """Append ``records`` (EpisodeRecord) to ``storage`` as episodes ``first_id, ...``, with
    their metadata (flat ``group/name`` keys, read back nested by Minari)."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    buffers = [
        EpisodeBuffer(
            id=first_id + j,
            seed=r.seed,
            observations=r.observations,
            actions=r.actions,
            rewards=r.rewards,
            terminations=r.terminations,
            truncations=r.truncations,
            infos=r.infos,
        )
        for j, r in enumerate(records)
    ]
    storage.update_episodes(buffers)
    storage.update_episode_metadata(
        [r.metadata for r in records], range(first_id, first_id + len(records))
    )


def merge_shards(shard_paths: list[Path], target: Path, spec, metadata: dict) -> tuple[int, int]:
    """Write the dataset at ``target`` (its ``data`` folder) from the shard storages, in order:
    episode j of the merged dataset is the j-th of the shards read one after the other, and
    keeps its metadata (``index`` set to j). Built in a temporary folder and renamed into
    place, so a dataset folder is complete or absent. Returns (episodes, steps)."""
    require("minari", "h5py")
    import h5py
    from minari import __version__ as minari_version

    tmp = target.with_name(target.name + ".merging")
    if tmp.exists():
        shutil.rmtree(tmp)
    storage = new_storage(tmp, spec)
    episodes = steps = 0
    with h5py.File(tmp / _MAIN_FILE, "a", track_order=True) as out:
        for path in shard_paths:
            with h5py.File(path / _MAIN_FILE, "r") as src:
                count = json.loads((path / "metadata.json").read_text())["total_episodes"]
                for j in range(count):
                    name = f"episode_{episodes}"
                    src.copy(src[f"episode_{j}"], out, name=name)
                    out[name].attrs["id"] = episodes
                    out[name].attrs["index"] = episodes
                    steps += int(out[name].attrs["total_steps"])
                    episodes += 1
    storage.update_metadata(
        {
            **metadata,
            "minari_version": minari_version,
            "total_episodes": episodes,
            "total_steps": steps,
            "dataset_size": storage.get_size(),
        }
    )
    if target.exists():
        shutil.rmtree(target)
    os.replace(tmp, target)
    return episodes, steps


def load_dataset(root: str | os.PathLike, dataset_id: str):
    """The :class:`minari.MinariDataset` ``dataset_id`` under ``root`` (what
    ``MINARI_DATASETS_PATH=root`` and ``minari.load_dataset(dataset_id)`` give)."""
    require("minari", "h5py")
    from minari import MinariDataset

    data = dataset_dir(root, dataset_id) / "data"
    if not (data / "metadata.json").exists():
        from torchplan.errors import InputError

        raise InputError(
            f"load_dataset(dataset_id): no dataset {dataset_id!r} under {str(root)!r} (expected "
            f"{data}/metadata.json)"
        )
    return MinariDataset(data)


def episode_metadata(dataset, indices) -> list[dict]:
    """The torchplan metadata of episodes ``indices`` of a Minari dataset, nested by group
    (``meta["plan"]["path"]``), numbers as Python scalars, arrays as numpy arrays."""

    def plain(v):
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, bytes):
            return v.decode()
        return v

    return [plain(m) for m in dataset.storage.get_episode_metadata(list(indices))]
