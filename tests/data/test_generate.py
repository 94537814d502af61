"""Generation in one process: the Minari round trip, determinism, failures kept, resumption."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("minari")
pytest.importorskip("h5py")
pytest.importorskip("tqdm")

import minari

from torchplan.data import (
    GenerateConfig,
    episode_metadata,
    generate,
    load_dataset,
)
from torchplan.errors import InputError

from .helpers import assert_same_episodes, small_config

REPO = Path(__file__).resolve().parents[2]


def replay(dataset, index: int) -> None:
    """Recover the env, reset it with the episode's seed, replay the actions: the recorded
    observations, rewards and end flags come back."""
    env = dataset.recover_environment()
    ep = dataset[index]
    meta = episode_metadata(dataset, [index])[0]
    obs, _ = env.reset(seed=meta["seed"])
    for key, value in obs.items():
        np.testing.assert_allclose(value, ep.observations[key][0], atol=1e-5)
    for t, action in enumerate(ep.actions):
        obs, reward, terminated, truncated, _ = env.step(action)
        for key, value in obs.items():
            np.testing.assert_allclose(value, ep.observations[key][t + 1], atol=1e-5)
        assert reward == pytest.approx(float(ep.rewards[t]), abs=1e-5)
        assert terminated == bool(ep.terminations[t]) and truncated == bool(ep.truncations[t])
    assert ep.terminations[-1] or ep.truncations[-1]  # the episode ran to its end
    env.close()


def test_minari_round_trip(reference, monkeypatch):
    root, config, report = reference
    assert report.episodes == config.episodes and report.shards_run == config.shards
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    dataset = minari.load_dataset(config.dataset_id)  # Minari's own loader finds it
    assert dataset.total_episodes == config.episodes
    assert dataset.total_steps == report.steps == sum(len(e.actions) for e in dataset)
    env = dataset.recover_environment()
    assert env.spec.id == "torchplan/Maze2D-v0" and env.spec.kwargs["level"] == 1
    assert env.observation_space == dataset.observation_space
    metas = episode_metadata(dataset, range(dataset.total_episodes))
    assert [m["seed"] for m in metas] == [config.seed + g for g in range(config.episodes)]
    assert [m["index"] for m in metas] == list(range(config.episodes))
    for i, meta in enumerate(metas):
        ep = dataset[i]
        np.testing.assert_array_equal(meta["start"], ep.observations["achieved_goal"][0])
        np.testing.assert_array_equal(meta["goal"], ep.observations["desired_goal"][0])
        assert meta["scene"]["discs"].shape[1] == 3
        assert meta["total_steps"] == len(ep.actions)
        assert (meta["plan"]["status"] == 0) == (meta["plan"]["status_name"] == "SOLVED")
        if meta["plan"]["status"] == 0:
            path = meta["plan"]["path"]
            assert path.ndim == 2 and path.shape[0] >= 2 and path.shape[1] == 2
            np.testing.assert_allclose(path[0], meta["start"], atol=1e-6)
            np.testing.assert_allclose(path[-1], meta["goal"], atol=1e-6)
        assert meta["success"] == bool(ep.infos["is_success"][-1])
        assert meta["timing"]["plan"] > 0 and meta["timing"]["rollout"] > 0
    summary = dataset.storage.metadata["torchplan"]["summary"]
    assert sum(summary["status"].values()) == config.episodes
    assert summary["success_rate"] == pytest.approx(np.mean([m["success"] for m in metas]))
    for i in (0, 7, 23):
        replay(dataset, i)


def test_panda_round_trip(tmp_path):
    config = GenerateConfig(
        "torchplan/PandaReach-v0", episodes=3, shards=1, seed=7, batch_size=3, dataset_id="t/p-v0"
    )
    report = generate(tmp_path, config, use_ray=False, progress=False)
    dataset = load_dataset(tmp_path, "t/p-v0")
    assert report.episodes == dataset.total_episodes == 3
    meta = episode_metadata(dataset, [0])[0]
    assert meta["scene"]["boxes"].shape[1] == 6 and np.ndim(meta["scene"]["yaw"]) == 0
    assert dataset[0].observations["achieved_goal"].shape[1] == 7
    replay(dataset, 0)


def test_failed_plans_are_kept(tmp_path):
    # a PRM of 2 samples connects little: most level-2 plans fail and must still be episodes
    config = small_config(
        episodes=8, shards=2, env_kwargs={"level": 2, "planner_samples": 2}, dataset_id="t/f-v0"
    )
    report = generate(tmp_path, config, use_ray=False, progress=False)
    dataset = load_dataset(tmp_path, "t/f-v0")
    metas = episode_metadata(dataset, range(dataset.total_episodes))
    assert report.episodes == len(metas) == 8
    failed = [m for m in metas if m["plan"]["status"] != 0]
    assert failed, "expected some failed plans with a 2-sample roadmap"
    for m in failed:
        assert m["plan"]["status_name"] in ("NOT_CONNECTED", "TIME_LIMIT", "PATH_REJECTED")
        np.testing.assert_array_equal(m["plan"]["path"], m["start"][None])
    assert report.summary["status"].get("SOLVED", 0) == 8 - len(failed)


def test_complete_dataset_is_left_and_other_settings_refused(reference):
    root, config, report = reference
    again = generate(root, config, use_ray=False, progress=False)
    assert again.shards_run == 0 and again.episodes == report.episodes
    with pytest.raises(InputError, match="other settings"):
        generate(root, small_config(seed=5), use_ray=False, progress=False)


def test_bad_settings():
    with pytest.raises(InputError, match="env_id"):
        GenerateConfig("CartPole-v1")
    with pytest.raises(InputError, match="shards"):
        GenerateConfig("torchplan/Maze2D-v0", episodes=4, shards=5)
    with pytest.raises(InputError, match="seed"):
        GenerateConfig("torchplan/Maze2D-v0", episodes=4, shards=1, seed=2**32 - 2)
    with pytest.raises(InputError, match="env_kwargs"):
        GenerateConfig("torchplan/Maze2D-v0", shards=1, env_kwargs={"device": "cuda"})
    with pytest.raises(InputError, match="no dataset"):
        load_dataset("/nonexistent", "x/y-v0")


def test_missing_extra_names_it(monkeypatch):
    from torchplan.data import _extras

    monkeypatch.setattr(_extras, "has", lambda module: module != "minari")
    with pytest.raises(ImportError, match=r"torchplan\[data\]"):
        _extras.require("minari")


def _cli(out: Path, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "torchplan", "data", "generate", "--env", "torchplan/Maze2D-v0",
        "--episodes", "24", "--shards", "3", "--seed", "100", "--batch-size", "4",
        "--level", "1", "--dataset-id", "test/maze2d/expert-v0", "--out", str(out),
        "--no-progress", *extra,
    ]  # fmt: skip


def _written(shards):
    """The shards renamed into place (not the temporary folders a shard is written in)."""
    return [p for p in shards.glob("shard-*-of-*/shard.json") if ".tmp-" not in p.parent.name]


def test_interrupt_and_resume(reference, tmp_path):
    """Ctrl-C after the first shard is written; the rerun skips it and the dataset has every
    episode once, the same as an uninterrupted run's."""
    root, config, _ = reference
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    shards = tmp_path / "test" / "maze2d" / "expert-v0" / ".shards"
    proc = subprocess.Popen(_cli(tmp_path, "--no-ray"), cwd=REPO, env=env, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not _written(shards):
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    written = len(_written(shards))
    if proc.returncode == 0:  # the last shard finished before the signal landed
        pytest.skip("the run ended before it could be interrupted")
    assert proc.returncode == 130, err.decode()
    assert "resume" in err.decode()
    assert 1 <= written < 3
    assert not (tmp_path / "test" / "maze2d" / "expert-v0" / "data").exists()
    done = subprocess.run(
        _cli(tmp_path, "--no-ray"), cwd=REPO, env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert f"{3 - written} shards run, {written} already written" in done.stdout
    assert_same_episodes(root, tmp_path, config.dataset_id)


def test_cli_in_process(tmp_path, capsys):
    from torchplan.cli import main

    argv = ["data", "generate", "--env", "torchplan/Maze2D-v0", "--episodes", "4", "--shards", "2"]
    assert main([*argv, "--out", str(tmp_path), "--no-ray", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "4 episodes" in text and "minari.load_dataset('torchplan/maze2d/expert-v0')" in text
    meta = json.loads((tmp_path / "torchplan/maze2d/expert-v0/data/metadata.json").read_text())
    assert meta["total_episodes"] == 4 and meta["dataset_id"] == "torchplan/maze2d/expert-v0"
    assert not (tmp_path / "torchplan/maze2d/expert-v0/.shards").exists()
    assert main([*argv, "--out", str(tmp_path), "--no-ray", "--env-kwargs", "{x"]) == 2


def test_progress_counts_episodes_on_disk(tmp_path):
    """The Ray progress count: finished shards whole, an unfinished one by its best attempt."""
    from torchplan.data._generate import _episodes_on_disk, _shard_path

    config = small_config(episodes=8, shards=2, dataset_id="t/progress-v0")
    generate(tmp_path, config, use_ray=False, progress=False, keep_shards=True)
    assert _episodes_on_disk(tmp_path, config, [0, 1]) == 8
    assert _episodes_on_disk(tmp_path, config, [1]) == 4
    done = _shard_path(tmp_path, config, 1)
    for suffix, count in (("tmp-1-aa", 1), ("tmp-2-bb", 3)):  # two attempts of shard 1
        attempt = done.with_name(f"{done.name}.{suffix}")
        attempt.mkdir()
        (attempt / "metadata.json").write_text(json.dumps({"total_episodes": count}))
    (done / "shard.json").rename(done / "moved.json")
    assert _episodes_on_disk(tmp_path, config, [0, 1]) == 4 + 3
