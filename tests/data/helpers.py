"""Helpers of the dataset tests: a small configuration and episode comparisons."""

from __future__ import annotations

import numpy as np


def small_config(**changes):
    """24 Maze2D level-1 episodes (straight lines and PRM plans) in 3 shards of 2 batches."""
    from torchplan.data import GenerateConfig

    settings = dict(
        env_id="torchplan/Maze2D-v0",
        episodes=24,
        shards=3,
        seed=100,
        batch_size=4,
        env_kwargs={"level": 1},
        dataset_id="test/maze2d/expert-v0",
    )
    settings.update(changes)
    return GenerateConfig(**settings)


def episodes_of(root, dataset_id) -> list[dict]:
    """Every episode of a dataset as plain arrays and its metadata without the timings."""
    from torchplan.data import episode_metadata, load_dataset

    dataset = load_dataset(root, dataset_id)
    out = []
    for i, meta in zip(
        range(dataset.total_episodes), episode_metadata(dataset, range(dataset.total_episodes))
    ):
        ep = dataset[i]
        meta.pop("timing")
        meta.pop("shard")
        out.append(
            {
                "observations": ep.observations,
                "actions": ep.actions,
                "rewards": ep.rewards,
                "terminations": ep.terminations,
                "truncations": ep.truncations,
                "meta": meta,
            }
        )
    return out


def same(a, b) -> bool:
    """Nested dicts / arrays equal exactly."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return bool(np.array_equal(np.asarray(a), np.asarray(b)))


def assert_same_episodes(root_a, root_b, dataset_id) -> None:
    a, b = episodes_of(root_a, dataset_id), episodes_of(root_b, dataset_id)
    assert len(a) == len(b)
    for i, (x, y) in enumerate(zip(a, b)):
        assert same(x, y), f"episode {i} differs"
