"""Generate a dataset of expert episodes: shards, run in one process or as Ray tasks, resumable.

The N episodes are cut into S shards of consecutive episode indices; episode g is episode 0 of
the environment seed ``seed + g``, so every shard has its own seeds and its content is a pure
function of the settings (a rerun or a retried task writes the same episodes). A shard is
written into a private temporary folder and renamed into place when complete, so a shard
folder exists only whole: a crash, a killed worker or a Ctrl-C loses at most the shards in
flight, and a rerun skips the shards already written. When all are there, they are merged into
one Minari dataset and their summaries into its metadata.

On Ray each shard is one task (``max_retries``, exceptions retried too) on its worker's own
device (a GPU when the cluster has GPUs); the progress bar counts the episodes the shard
folders hold (every shard storage brings its totals up to date after each batch), so no
process beyond the workers is needed. A worker keeps its vector environments for its later
shards. A local cluster started here runs its workers at normal priority (niceness 0, not
Ray's 15).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import shutil
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchplan.data._extras import has, require
from torchplan.errors import InputError, check_positive_int

__all__ = ["GenerateConfig", "GenerateReport", "default_dataset_id", "generate", "run_shard"]

_MAX_SEED = 2**32 - 1

# for a local cluster this module starts: workers at the driver's priority (Ray starts them at
# niceness 15, so that any other busy process on the machine takes their cores)
RAY_SYSTEM_CONFIG: dict[str, Any] = {"_system_config": {"worker_niceness": 0}}


def default_dataset_id(env_id: str) -> str:
    """``torchplan/PandaReach-v0`` -> ``torchplan/pandareach/expert-v0``."""
    name = env_id.split("/")[-1].split("-v")[0].lower()
    return f"torchplan/{name}/expert-v0"


@dataclass(frozen=True)
class GenerateConfig:
    """What to generate.

    Attributes:
        env_id: a registered torchplan environment id.
        episodes: episodes in the dataset (>= 1).
        shards: shards the episodes are cut into (1 ... episodes); the unit of work, retry
            and resumption.
        seed: episode g is episode 0 of environment seed ``seed + g``.
        batch_size: environments planned and rolled out together (>= 1).
        env_kwargs: the environment's keyword arguments (``level``, ``planner_samples``, ...);
            JSON values, recorded in the dataset's env spec.
        dataset_id: the Minari dataset id; None: :func:`default_dataset_id` of env_id.
        device: "auto" (CUDA when the process sees a GPU, else the CPU), or a torch device.
        retries: times a failed shard task is retried on Ray (>= 0).
    """

    env_id: str = "torchplan/PandaReach-v0"
    episodes: int = 1000
    shards: int = 8
    seed: int = 0
    batch_size: int = 64
    env_kwargs: dict = field(default_factory=dict)
    dataset_id: str | None = None
    device: str = "auto"
    retries: int = 3

    def __post_init__(self) -> None:
        from torchplan.envs import ENV_IDS

        if self.env_id not in ENV_IDS:
            raise InputError(
                f"GenerateConfig(env_id): expected one of {ENV_IDS}, got {self.env_id!r}"
            )
        check_positive_int(self.episodes, "GenerateConfig(episodes)")
        check_positive_int(self.shards, "GenerateConfig(shards)", upper=self.episodes)
        check_positive_int(self.batch_size, "GenerateConfig(batch_size)")
        seed = self.seed
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise InputError(f"GenerateConfig(seed): expected an int >= 0, got {seed!r}")
        if seed + self.episodes - 1 > _MAX_SEED:
            raise InputError(
                f"GenerateConfig(seed): episode g uses seed + g, so seed must be <= "
                f"{_MAX_SEED - self.episodes + 1} for {self.episodes} episodes, got {seed}"
            )
        r = self.retries
        if isinstance(r, bool) or not isinstance(r, int) or r < 0:
            raise InputError(f"GenerateConfig(retries): expected an int >= 0, got {r!r}")
        if not isinstance(self.env_kwargs, dict):
            raise InputError(
                f"GenerateConfig(env_kwargs): expected a dict, got {self.env_kwargs!r}"
            )
        for bad in ("device", "render_mode", "num_envs"):
            if bad in self.env_kwargs:
                raise InputError(f"GenerateConfig(env_kwargs): {bad!r} is not an env setting here")
        try:
            json.dumps(self.env_kwargs)
        except TypeError:
            raise InputError(
                f"GenerateConfig(env_kwargs): expected JSON values, got {self.env_kwargs!r}"
            ) from None
        if self.dataset_id is None:
            object.__setattr__(self, "dataset_id", default_dataset_id(self.env_id))
        if not isinstance(self.dataset_id, str) or not self.dataset_id.strip("/"):
            raise InputError(
                f"GenerateConfig(dataset_id): expected a name, got {self.dataset_id!r}"
            )

    def content(self) -> dict:
        """The settings that decide the episodes (device and retries do not)."""
        out = dataclasses.asdict(self)
        for key in ("device", "retries"):
            out.pop(key)
        return json.loads(json.dumps(out))  # as read back from a file: lists, not tuples

    def shard_range(self, shard: int) -> tuple[int, int]:
        """Episode indices [lo, hi) of ``shard``."""
        return shard * self.episodes // self.shards, (shard + 1) * self.episodes // self.shards


@dataclass
class GenerateReport:
    """What :func:`generate` did.

    Attributes:
        dataset_id, path: the dataset and its ``data`` folder.
        episodes, steps: totals in the dataset.
        shards_run, shards_skipped: shards generated by this call / found already written.
        seconds: wall time of this call.
        summary: the merged shard summaries (also in the dataset's metadata, ``torchplan``),
            and ``merge_s``, the seconds the merge took.
    """

    dataset_id: str
    path: Path
    episodes: int
    steps: int
    shards_run: int
    shards_skipped: int
    seconds: float
    summary: dict


def _shards_dir(root: Path, config: GenerateConfig) -> Path:
    from torchplan.data._minari import dataset_dir

    assert config.dataset_id is not None  # GenerateConfig.__post_init__ fills it in
    return dataset_dir(root, config.dataset_id) / ".shards"


def _shard_path(root: Path, config: GenerateConfig, shard: int) -> Path:
    return _shards_dir(root, config) / f"shard-{shard:05d}-of-{config.shards:05d}"


def _device(name: str):
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


@functools.lru_cache(maxsize=4)
def _vector_env(env_id: str, num_envs: int, device: str, env_kwargs_json: str):
    """A vector environment for shards, kept for the process's later shards (a Ray worker runs
    many). It draws no episodes ahead: each of its environments lives one episode per reset."""
    import gymnasium as gym

    kwargs = {**json.loads(env_kwargs_json), "prefetch_episodes": 0}
    return gym.make_vec(env_id, num_envs=num_envs, device=device, **kwargs)


def _batches(lo: int, hi: int, batch_size: int) -> list[tuple[int, int]]:
    """[lo, hi) cut into the fewest batches of at most ``batch_size``, of near-equal sizes
    (two sizes at most, so few vector environments are built)."""
    count = -(-(hi - lo) // batch_size)
    return [(lo + k * (hi - lo) // count, lo + (k + 1) * (hi - lo) // count) for k in range(count)]


def run_shard(config: GenerateConfig, root: str, shard: int, progress=None) -> dict:
    """Generate shard ``shard`` under ``root`` unless it is written already; returns its
    summary. ``progress(shard, episodes_done)`` is called after each batch."""
    from torchplan.data._minari import EpisodeWriter, env_spec
    from torchplan.data._rollout import expert_episodes

    final = _shard_path(Path(root), config, shard)
    if (final / "shard.json").exists():
        return json.loads((final / "shard.json").read_text())
    final.parent.mkdir(parents=True, exist_ok=True)
    # the pid names the process writing it (a worker to find, say); the suffix keeps retries apart
    tmp = final.with_name(f"{final.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    started, t_start = time.time(), time.perf_counter()
    device = _device(config.device)
    spec = env_spec(config.env_id, config.env_kwargs)
    kwargs_json = json.dumps(config.env_kwargs, sort_keys=True)
    lo, hi = config.shard_range(shard)
    counts: dict[str, int] = {}
    totals = dict(episodes=0, steps=0, successes=0, plan_s=0.0, rollout_s=0.0, write_s=0.0)
    prm: dict[str, float] = {}
    t0 = time.perf_counter()
    writer = EpisodeWriter(tmp, spec, first_id=lo)
    totals["write_s"] += time.perf_counter() - t0
    with writer:
        for start, stop in _batches(lo, hi, config.batch_size):
            n = stop - start
            venv = _vector_env(config.env_id, n, str(device), kwargs_json)
            records = expert_episodes(venv, [config.seed + g for g in range(start, stop)])
            for g, record in zip(range(start, stop), records):
                record.metadata["index"] = g
                record.metadata["shard"] = shard
                name = record.metadata["plan/status_name"]
                counts[name] = counts.get(name, 0) + 1
                totals["steps"] += record.steps
                totals["successes"] += int(record.metadata["success"])
            totals["episodes"] += n
            totals["plan_s"] += records[0].batch["plan"]
            totals["rollout_s"] += records[0].batch["rollout"]
            for key, value in records[0].batch.items():
                if key.startswith("prm_"):
                    prm[key[4:]] = prm.get(key[4:], 0.0) + value
            t0 = time.perf_counter()
            writer.write(records)
            totals["write_s"] += time.perf_counter() - t0
            if progress is not None:
                progress(shard, stop - lo)
        t0 = time.perf_counter()
    totals["write_s"] += time.perf_counter() - t0  # the close
    summary = {"shard": shard, "range": [lo, hi], "device": str(device), "pid": os.getpid()}
    summary.update(started=started, seconds=time.perf_counter() - t_start)
    summary["status"] = counts
    summary["prm_s"] = prm
    summary.update(totals)
    (tmp / "shard.json").write_text(json.dumps(summary))
    try:
        os.rename(tmp, final)
    except OSError:  # another attempt finished first: its copy has the same episodes
        if not (final / "shard.json").exists():
            raise
        shutil.rmtree(tmp, ignore_errors=True)
    return summary


class _Counter:
    """Episodes done per shard (the latest report of each; a retry starts its shard over)."""

    def __init__(self) -> None:
        self.done: dict[int, int] = {}

    def report(self, shard: int, episodes: int) -> None:
        self.done[shard] = episodes

    def total(self) -> int:
        return sum(self.done.values())


def _run_local(config, root, todo, bar) -> dict[int, dict]:
    counter = _Counter()
    base = bar.n

    def progress(shard: int, episodes: int) -> None:
        counter.report(shard, episodes)
        bar.n = base + counter.total()
        bar.refresh()

    return {k: run_shard(config, str(root), k, progress) for k in todo}


def _episodes_on_disk(root: Path, config: GenerateConfig, todo: list[int]) -> int:
    """Episodes of the shards ``todo`` written so far, as their folders show: a finished
    shard's count, else the most that one of its attempts has written (a shard's storage
    brings its totals up to date after every batch)."""
    done: dict[int, int] = {}
    wanted = set(todo)
    for folder in _shards_dir(root, config).glob("shard-*-of-*"):
        shard = int(folder.name.split("-")[1])
        if shard not in wanted:
            continue
        try:
            if ".tmp-" in folder.name:
                count = json.loads((folder / "metadata.json").read_text())["total_episodes"]
            else:
                count = json.loads((folder / "shard.json").read_text())["episodes"]
        except (OSError, ValueError, KeyError):  # not there yet, or being rewritten
            continue
        done[shard] = max(done.get(shard, 0), count)
    return sum(done.values())


def _run_ray(config, root, todo, bar, address) -> dict[int, dict]:
    require("ray")
    import ray

    own = not ray.is_initialized()
    if own:
        starts = address is None and "RAY_ADDRESS" not in os.environ  # a new local cluster
        ray.init(address=address, include_dashboard=False, **(RAY_SYSTEM_CONFIG if starts else {}))
    try:
        gpus = 1 if ray.cluster_resources().get("GPU", 0) >= 1 else 0
        task = ray.remote(run_shard).options(
            num_cpus=1, num_gpus=gpus, max_retries=config.retries, retry_exceptions=True
        )
        refs = {task.remote(config, str(root), k): k for k in todo}
        base, out, pending = bar.n, {}, list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=0.5)
                for ref in ready:
                    out[refs[ref]] = ray.get(ref)
                bar.n = base + _episodes_on_disk(root, config, todo)
                bar.refresh()
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        return out
    finally:
        if own:
            ray.shutdown()


def _merge_summaries(summaries: list[dict]) -> dict:
    status: dict[str, int] = {}
    for s in summaries:
        for k, v in s["status"].items():
            status[k] = status.get(k, 0) + v
    keys = ("episodes", "steps", "successes", "plan_s", "rollout_s", "write_s")
    totals = {k: sum(s[k] for s in summaries) for k in keys}
    prm: dict[str, float] = {}
    for s in summaries:
        for k, v in s["prm_s"].items():
            prm[k] = prm.get(k, 0.0) + v
    n = max(totals["episodes"], 1)
    return {
        **totals,
        "status": status,
        "prm_s": prm,
        "success_rate": totals["successes"] / n,
        "plan_s_per_episode": totals["plan_s"] / n,
        "write_s_per_episode": totals["write_s"] / n,
        "shards": summaries,
    }


def generate(
    root: str | os.PathLike,
    config: GenerateConfig,
    *,
    use_ray: bool | None = None,
    address: str | None = None,
    progress: bool = True,
    keep_shards: bool = False,
) -> GenerateReport:
    """Generate ``config``'s dataset under the Minari datasets root ``root``, resuming from
    the shards already written there; returns a :class:`GenerateReport`.

    use_ray: True runs the shards as Ray tasks (connecting to ``address``, or to the Ray
    already initialised in this process, or starting a local one); False in this process;
    None: on Ray when ray is installed. On a cluster of several machines ``root`` must be a
    folder they all see (a shared file system): the workers write their shards there.
    keep_shards: keep the shard storages after the merge.
    A dataset already complete with the same settings is left as it is; one with other
    settings is an error (choose another dataset id).
    """
    require("minari", "h5py", "tqdm")
    from tqdm import tqdm

    from torchplan.data._minari import dataset_dir, env_spec, merge_shards

    if not isinstance(config, GenerateConfig):
        raise InputError(f"generate(config): expected a GenerateConfig, got {config!r}")
    assert config.dataset_id is not None  # GenerateConfig.__post_init__ fills it in
    t0 = time.perf_counter()
    root = Path(root)
    data = dataset_dir(root, config.dataset_id) / "data"
    content = config.content()
    if (data / "metadata.json").exists():
        meta = json.loads((data / "metadata.json").read_text())
        if meta.get("torchplan", {}).get("config") != content:
            raise InputError(
                f"generate: {data} holds a dataset made with other settings; choose another "
                f"dataset_id or delete it"
            )
        tp = meta["torchplan"]
        return GenerateReport(
            config.dataset_id, data, meta["total_episodes"], meta["total_steps"], 0,
            config.shards, time.perf_counter() - t0, tp["summary"],
        )  # fmt: skip
    shards_dir = _shards_dir(root, config)
    shards_dir.mkdir(parents=True, exist_ok=True)
    recorded = shards_dir / "config.json"
    if recorded.exists() and json.loads(recorded.read_text()) != content:
        raise InputError(
            f"generate: {shards_dir} holds shards made with other settings; choose another "
            f"dataset_id or delete it"
        )
    recorded.write_text(json.dumps(content))
    for stale in shards_dir.glob("*.tmp-*"):  # left by an interrupted or killed attempt
        shutil.rmtree(stale, ignore_errors=True)
    paths = [_shard_path(root, config, k) for k in range(config.shards)]
    todo = [k for k, p in enumerate(paths) if not (p / "shard.json").exists()]
    done = sum(config.shard_range(k)[1] - config.shard_range(k)[0] for k in range(config.shards))
    done -= sum(config.shard_range(k)[1] - config.shard_range(k)[0] for k in todo)
    if use_ray is None:
        use_ray = has("ray")
    with tqdm(total=config.episodes, initial=done, unit="ep", disable=not progress) as bar:
        if todo and use_ray:
            _run_ray(config, root, todo, bar, address)
        elif todo:
            _run_local(config, root, todo, bar)
    summaries = [json.loads((p / "shard.json").read_text()) for p in paths]
    summary = _merge_summaries(summaries)
    metadata = {
        "dataset_id": config.dataset_id,
        "algorithm_name": "torchplan PRM expert",
        "description": (
            f"Expert episodes of {config.env_id}: each a scene, start and goal drawn from an "
            f"environment seed, a path planned by the environment's PRM, and the expert's "
            f"rollout along it. Episode metadata: scene, start, goal, plan path, status, timings."
        ),
        "requirements": ["torchplan"],
        "torchplan": {"config": content, "summary": summary},
    }
    t_merge = time.perf_counter()
    spec = env_spec(config.env_id, config.env_kwargs)
    episodes, steps = merge_shards(paths, data, spec, metadata)
    summary["merge_s"] = time.perf_counter() - t_merge
    if not keep_shards:
        shutil.rmtree(shards_dir, ignore_errors=True)
    return GenerateReport(
        config.dataset_id, data, episodes, steps, len(todo), config.shards - len(todo),
        time.perf_counter() - t0, summary,
    )  # fmt: skip
