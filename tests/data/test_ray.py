"""Generation on a real local Ray cluster: the same episodes as in one process, a killed worker
retried with no episode lost or duplicated."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("minari")
pytest.importorskip("h5py")

from torchplan.data import episode_metadata, generate, load_dataset  # noqa: E402

from .helpers import assert_same_episodes, small_config  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_ray_matches_one_process(cluster, reference, tmp_path):
    root, config, report = reference
    out = generate(tmp_path, config, use_ray=True, progress=False)
    assert out.shards_run == config.shards and out.episodes == report.episodes
    assert_same_episodes(root, tmp_path, config.dataset_id)


def _writer_mid_shard(shards_dir, deadline):
    """(pid, folder) of a shard attempt that has written episodes but not finished."""
    while time.monotonic() < deadline:
        for tmp in shards_dir.glob("shard-*.tmp-*"):
            try:
                meta = json.loads((tmp / "metadata.json").read_text())
            except (OSError, ValueError):
                continue
            if meta.get("total_episodes", 0) >= 1 and not (tmp / "shard.json").exists():
                return int(tmp.name.split(".tmp-")[1].split("-")[0]), tmp
        time.sleep(0.005)
    return None, None


def test_killed_worker_is_retried(cluster, tmp_path):
    # one episode per batch, so that each shard attempt writes several times before it ends
    config = small_config(batch_size=1, shards=2)
    shards_dir = tmp_path / "test" / "maze2d" / "expert-v0" / ".shards"
    result, error = {}, []

    def run():
        try:
            result["report"] = generate(
                tmp_path, config, use_ray=True, progress=False, keep_shards=True
            )
        except BaseException as exc:  # surfaced in the test thread below
            error.append(exc)

    thread = threading.Thread(target=run)
    thread.start()
    pid, folder = _writer_mid_shard(shards_dir, time.monotonic() + 120)
    assert pid is not None, "no shard attempt was seen mid-way"
    os.kill(pid, signal.SIGKILL)  # the Ray worker running that shard
    thread.join(timeout=240)
    assert not thread.is_alive() and not error, error
    report = result["report"]
    assert report.episodes == config.episodes and report.shards_run == config.shards
    shard = int(folder.name.split("-")[1])
    summary = json.loads((shards_dir / folder.name.split(".tmp-")[0] / "shard.json").read_text())
    assert summary["shard"] == shard and summary["pid"] != pid  # written by the retry
    dataset = load_dataset(tmp_path, config.dataset_id)
    seeds = [m["seed"] for m in episode_metadata(dataset, range(dataset.total_episodes))]
    assert seeds == [config.seed + g for g in range(config.episodes)]  # each once, in order
    # the same episodes as an uninterrupted run of the same settings in this process
    generate(tmp_path / "local", config, use_ray=False, progress=False)
    assert_same_episodes(tmp_path / "local", tmp_path, config.dataset_id)
