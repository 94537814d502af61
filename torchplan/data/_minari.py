"""Episodes to and from Minari datasets (the HDF5 format), and the merge of shards into one.

A dataset lives where Minari looks for it: ``ROOT/<dataset id>/data`` (``metadata.json`` and
``main_data.hdf5``), so ``MINARI_DATASETS_PATH=ROOT`` and ``minari.load_dataset(id)`` load it
and ``dataset.recover_environment()`` makes the single environment the episodes came from.
Shards are written under ``ROOT/<dataset id>/.shards`` (hidden, so Minari's listing skips
them), each an HDF5 file of its episodes named by their dataset index. The merge moves the
shard files into the dataset's ``data/episodes`` folder and makes ``main_data.hdf5`` hold one
HDF5 external link per episode, ``episode_<j>`` to its group in its shard file (a relative
link, which HDF5 resolves beside ``main_data.hdf5``, so the ``data`` folder can be moved or
copied whole): Minari reads the episodes through the links as if they were in the one file, and
merging costs one link per episode rather than a copy of its data.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np

from torchplan.data._extras import require
from torchplan.errors import InputError

__all__ = [
    "EpisodeWriter",
    "dataset_dir",
    "env_spec",
    "episode_metadata",
    "load_dataset",
    "merge_shards",
    "new_storage",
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


@functools.lru_cache(maxsize=8)
def _spaces(spec_json: str) -> tuple[gym.Space, gym.Space]:
    """(observation space, action space) of the single environment of a spec, made once per
    process (building the environment loads its robot model)."""
    env = gym.make(gym.envs.registration.EnvSpec.from_json(spec_json))
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def new_storage(path: Path, spec):
    """An empty HDF5 Minari storage at ``path`` for episodes of the environment ``spec``."""
    require("minari", "h5py")
    from minari.dataset.minari_storage import MinariStorage

    observation_space, action_space = _spaces(spec.to_json())
    return MinariStorage.new(
        path,
        observation_space=observation_space,
        action_space=action_space,
        env_spec=spec,
        data_format=DATA_FORMAT,
    )


class EpisodeWriter:
    """Episodes appended to a new Minari HDF5 storage at ``path``, its file held open; the
    first is episode ``first_id`` (a shard's first dataset index; 0 for a storage of its own).

    Each episode is written as Minari's HDF5 storage lays one out and reads it back: a group
    ``episode_<id>`` with attributes ``id``, ``seed``, ``total_steps`` and the episode's metadata
    (flat ``group/name`` keys, read back nested by Minari), datasets ``observations/<key>``,
    ``actions``, ``rewards``, ``terminations``, ``truncations`` and ``infos/<key>``. The
    datasets are small and written whole once, so they are compact (stored in their object
    header) or contiguous rather than chunked, through h5py's low-level calls: per-episode
    HDF5 objects are what writing costs. :meth:`write` also brings the storage's
    ``metadata.json`` totals up to date, so the storage is a loadable Minari dataset after
    every call.
    """

    def __init__(self, path: Path, spec, first_id: int = 0) -> None:
        import h5py

        self.storage = new_storage(path, spec)
        self.file = h5py.File(path / _MAIN_FILE, "w", track_order=True)
        self.first_id = first_id
        self.episodes = self.steps = 0

    def write(self, records) -> None:
        """Append ``records`` (EpisodeRecord) as the next episodes, in order."""
        from h5py import h5g

        root = self.file.id
        for r in records:
            index = self.first_id + self.episodes
            group = h5g.create(root, f"episode_{index}".encode())
            _attrs(group, {"id": index, "seed": r.seed, "total_steps": r.steps})
            _attrs(group, r.metadata)
            _group(group, b"observations", r.observations)
            _dataset(group, b"actions", r.actions)
            _dataset(group, b"rewards", r.rewards)
            _dataset(group, b"terminations", r.terminations)
            _dataset(group, b"truncations", r.truncations)
            _group(group, b"infos", r.infos)
            self.episodes += 1
            self.steps += r.steps
        self.file.flush()
        self.storage.update_metadata({"total_episodes": self.episodes, "total_steps": self.steps})

    def close(self) -> None:
        self.file.close()
        self.storage.update_metadata({"dataset_size": self.storage.get_size()})

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_COMPACT_BYTES = 16_384  # HDF5 keeps compact data in the object header (64 KiB at most)


@functools.cache
def _layouts():
    from h5py import h5d, h5p

    compact = h5p.create(h5p.DATASET_CREATE)
    compact.set_layout(h5d.COMPACT)
    contiguous = h5p.create(h5p.DATASET_CREATE)
    contiguous.set_layout(h5d.CONTIGUOUS)
    return compact, contiguous


@functools.lru_cache(maxsize=64)
def _type(dtype: np.dtype):
    from h5py import h5t

    return h5t.py_create(dtype, logical=True)  # bool as HDF5's enum, as h5py writes it


@functools.lru_cache(maxsize=1024)
def _space(shape: tuple[int, ...]):
    """A dataspace of ``shape``, shared by the objects of that shape (HDF5 copies it)."""
    from h5py import h5s

    return h5s.create_simple(shape) if shape else h5s.create(h5s.SCALAR)


def _contiguous(value) -> np.ndarray:
    """``value`` as a C-contiguous array of its own shape (0-d stays 0-d)."""
    array = np.asarray(value)
    return array if array.flags.c_contiguous else np.ascontiguousarray(array)


def _dataset(group, name: bytes, value) -> None:
    from h5py import h5d, h5s

    array = _contiguous(value)
    compact, contiguous = _layouts()
    dcpl = compact if array.nbytes <= _COMPACT_BYTES else contiguous
    kind = _type(array.dtype)
    dset = h5d.create(group, name, kind, _space(array.shape), dcpl=dcpl)
    if array.size:
        dset.write(h5s.ALL, h5s.ALL, array, mtype=kind)


def _group(parent, name: bytes, arrays: dict) -> None:
    from h5py import h5g

    group = h5g.create(parent, name)
    for key, value in arrays.items():
        _dataset(group, key.encode(), value)


def _attrs(group, values: dict) -> None:
    """Attributes as h5py writes them: numbers and arrays in their dtype, text as UTF-8."""
    import h5py
    from h5py import h5a

    for key, value in values.items():
        if isinstance(value, str):
            h5py.Group(group).attrs[key] = value  # variable-length UTF-8, read back as str
            continue
        array = _contiguous(value)
        kind = _type(array.dtype)
        h5a.create(group, key.encode(), kind, _space(array.shape)).write(array, mtype=kind)


def merge_shards(shard_paths: list[Path], target: Path, spec, metadata: dict) -> tuple[int, int]:
    """Write the dataset at ``target`` (its ``data`` folder) from the shard storages, in order
    (shard k's episodes written by an :class:`EpisodeWriter` whose ``first_id`` is the number
    of episodes of the shards before it): the shard files become ``data/episodes/<shard>.hdf5``
    (hard links where the file system has them, else copies, so the shards can be kept) and
    ``main_data.hdf5`` links to every episode. Built in a temporary folder and renamed into
    place, so a dataset folder is complete or absent. Returns (episodes, steps)."""
    require("minari", "h5py")
    import h5py
    from minari import __version__ as minari_version

    tmp = target.with_name(target.name + ".merging")
    if tmp.exists():
        shutil.rmtree(tmp)
    storage = new_storage(tmp, spec)
    (tmp / "episodes").mkdir()
    episodes = steps = 0
    with h5py.File(tmp / _MAIN_FILE, "w", track_order=True) as out:
        for path in shard_paths:
            shard = json.loads((path / "metadata.json").read_text())
            name = f"episodes/{path.name}.hdf5"
            try:
                os.link(path / _MAIN_FILE, tmp / name)
            except OSError:  # no hard links here (another file system, say): a copy
                shutil.copyfile(path / _MAIN_FILE, tmp / name)
            count = shard["total_episodes"]
            with h5py.File(tmp / name, "r") as src:
                ends = {f"episode_{episodes}", f"episode_{episodes + count - 1}"} if count else ()
                if not all(e in src for e in ends):
                    raise InputError(
                        f"merge_shards: {path} does not hold episodes {episodes}..."
                        f"{episodes + count - 1} under their dataset indices (written by another "
                        f"torchplan version?); delete the shards folder and generate again"
                    )
            for j in range(episodes, episodes + count):
                out[f"episode_{j}"] = h5py.ExternalLink(name, f"/episode_{j}")
            episodes += count
            steps += shard["total_steps"]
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
