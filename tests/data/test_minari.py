"""The episode writer against Minari's own: the same episodes read back; the merged dataset's
links resolve wherever its folder goes."""

from __future__ import annotations

import shutil

import gymnasium as gym
import pytest

pytest.importorskip("minari")
pytest.importorskip("h5py")

import h5py
import minari
from minari.data_collector.episode_buffer import EpisodeBuffer
from minari.dataset.episode_data import EpisodeData
from minari.dataset.minari_storage import MinariStorage

from torchplan.data._minari import EpisodeWriter, env_spec, new_storage
from torchplan.data._rollout import expert_episodes

from .helpers import assert_same_episodes, same


def _records(env_id: str, seeds: list[int]):
    venv = gym.make_vec(env_id, num_envs=len(seeds), level=1, prefetch_episodes=0)
    try:
        return expert_episodes(venv, seeds)
    finally:
        venv.close()


def _read(path):
    """(storage, episodes, metadata) as Minari reads a storage back."""
    storage = MinariStorage.read(path)
    episodes = [EpisodeData(**e) for e in storage.get_episodes(range(storage.total_episodes))]
    metas = list(storage.get_episode_metadata(range(storage.total_episodes)))
    return storage, episodes, metas


@pytest.mark.parametrize("env_id", ["torchplan/Maze2D-v0", "torchplan/PandaReach-v0"])
def test_writer_matches_minari_storage(tmp_path, env_id):
    records = _records(env_id, [3, 4, 5])
    spec = env_spec(env_id, {"level": 1})
    with EpisodeWriter(tmp_path / "ours", spec) as writer:
        writer.write(records[:2])
        writer.write(records[2:])
    theirs = new_storage(tmp_path / "theirs", spec)
    theirs.update_episodes(
        [
            EpisodeBuffer(
                id=i,
                seed=r.seed,
                observations=r.observations,
                actions=r.actions,
                rewards=r.rewards,
                terminations=r.terminations,
                truncations=r.truncations,
                infos=r.infos,
            )
            for i, r in enumerate(records)
        ]
    )
    theirs.update_episode_metadata([r.metadata for r in records], range(len(records)))
    a, eps_a, meta_a = _read(tmp_path / "ours")
    b, eps_b, meta_b = _read(tmp_path / "theirs")
    assert a.total_episodes == b.total_episodes == 3 and a.total_steps == b.total_steps
    for x, y in zip(eps_a, eps_b):
        for field in ("observations", "actions", "rewards", "terminations", "truncations"):
            u, v = getattr(x, field), getattr(y, field)
            assert same(u, v), field
            if not isinstance(u, dict):
                assert u.dtype == v.dtype, field
        assert same(x.infos, y.infos)
        assert all(x.infos[k].dtype == y.infos[k].dtype for k in y.infos)
    for m, n in zip(meta_a, meta_b):
        assert same(m, n)
        flat_m = {k: v for k, v in m.items() if not isinstance(v, dict)}
        flat_n = {k: v for k, v in n.items() if not isinstance(v, dict)}
        assert {k: type(v) for k, v in flat_m.items()} == {k: type(v) for k, v in flat_n.items()}


def test_merged_dataset_links_and_moves(reference, tmp_path, monkeypatch):
    root, config, report = reference
    data = root.joinpath(*config.dataset_id.split("/"), "data")
    with h5py.File(data / "main_data.hdf5", "r") as f:
        links = [f.get(name, getlink=True) for name in f]
    assert len(links) == config.episodes
    assert all(isinstance(link, h5py.ExternalLink) for link in links)
    assert sorted(p.name for p in (data / "episodes").iterdir()) == [
        f"shard-{k:05d}-of-{config.shards:05d}.hdf5" for k in range(config.shards)
    ]
    # the data folder copied to another root and read from another working directory
    moved = tmp_path / "elsewhere"
    shutil.copytree(data, moved.joinpath(*config.dataset_id.split("/"), "data"))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(moved))
    dataset = minari.load_dataset(config.dataset_id)
    assert dataset.total_episodes == report.episodes and dataset.total_steps == report.steps
    assert_same_episodes(root, moved, config.dataset_id)
    ids = [m["id"] for m in dataset.storage.get_episode_metadata(range(config.episodes))]
    assert ids == list(range(config.episodes))


def test_merge_refuses_shards_without_dataset_indices(tmp_path):
    from torchplan.data import generate
    from torchplan.data._generate import _shard_path
    from torchplan.data._minari import merge_shards
    from torchplan.errors import InputError

    from .helpers import small_config

    config = small_config(episodes=8, shards=2, dataset_id="t/renamed-v0")
    generate(tmp_path, config, use_ray=False, progress=False, keep_shards=True)
    paths = [_shard_path(tmp_path, config, k) for k in range(2)]
    with h5py.File(paths[1] / "main_data.hdf5", "a") as f:  # as if numbered from 0
        for j in range(4):
            f.move(f"episode_{4 + j}", f"episode_{j}")
    spec = env_spec(config.env_id, config.env_kwargs)
    with pytest.raises(InputError, match="dataset indices"):
        merge_shards(paths, tmp_path / "data", spec, {})
