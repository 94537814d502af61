"""``torchplan data bench``: how fast datasets are generated, what writing costs, resumption.

Sections:

* ``speed``: expert trajectories per second for PandaReach and Maze2D, the same settings run
  in one process (``use_ray=False``) with torch's default threads and with one thread, and as
  Ray tasks on a local cluster of ``--workers`` CPUs (started before the clock, its workers at
  the bench's own priority; one thread per task, Ray's default), each timed from ``generate``
  to the merged dataset, after a small untimed run of each (imports, robot models, Ray's
  worker processes). The modes alternate ``--repeat`` times; medians are reported.
* writing: from the one-process runs' shard summaries, seconds per episode spent writing the
  shards (Minari HDF5, from opening a shard's file to closing it) and merging them, against
  seconds spent in the batched planning call and in the rollout (the ratios from the
  one-thread run, whose planning is not slowed by idle threads).
* ``resume``: ``--resume-episodes`` Maze2D episodes by ``torchplan data generate`` in a child
  process, interrupted (SIGINT) once about half the shards are written, then the same command
  again; checks that every episode index and seed is in the dataset exactly once.

The load average (1 min) before and after each section is recorded beside the numbers. Results
go to ``bench_out/data.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["main"]

ENVS = ("torchplan/PandaReach-v0", "torchplan/Maze2D-v0")


def _load() -> float:
    return os.getloadavg()[0]


def _costs(summary: dict) -> dict:
    """Seconds per episode in the batched planning call, the rollout, the writing of the
    shards and the merge of the shards into the dataset."""
    n = summary["episodes"]
    return {k: summary[f"{k}_s"] / n for k in ("plan", "rollout", "write", "merge")}


def _speed(args) -> dict:
    import ray
    import torch

    from torchplan.data._generate import RAY_SYSTEM_CONFIG, GenerateConfig, generate

    out: dict = {}
    ray.init(
        num_cpus=args.workers, include_dashboard=False, log_to_driver=False, **RAY_SYSTEM_CONFIG
    )
    try:
        for env_id in args.envs.split(","):
            config = GenerateConfig(
                env_id, episodes=args.episodes, shards=args.shards, seed=args.seed,
                env_kwargs={"level": args.level}, dataset_id="bench/speed-v0",
            )  # fmt: skip
            runs: dict[str, list] = {"one_process": [], "one_process_1_thread": [], "ray": []}
            warm = GenerateConfig(
                env_id, episodes=2 * args.workers, shards=args.workers,
                env_kwargs={"level": args.level}, dataset_id="bench/warm-v0",
            )  # fmt: skip
            for use_ray in (False, True):  # imports, robot models and Ray workers made once
                root = Path(tempfile.mkdtemp(prefix="torchplan-warm-"))
                generate(root, warm, use_ray=use_ray, progress=False)
                shutil.rmtree(root, ignore_errors=True)
            summaries: dict[str, list] = {"one_process": [], "one_process_1_thread": []}
            merges: dict[str, list] = {mode: [] for mode in runs}
            load_before = _load()
            for _ in range(args.repeat):
                for mode in runs:
                    root = Path(tempfile.mkdtemp(prefix="torchplan-bench-"))
                    threads = torch.get_num_threads()
                    if mode == "one_process_1_thread":
                        torch.set_num_threads(1)  # as each Ray task runs
                    t0 = time.perf_counter()
                    try:
                        report = generate(root, config, use_ray=mode == "ray", progress=False)
                    finally:
                        torch.set_num_threads(threads)
                    seconds = time.perf_counter() - t0
                    assert report.episodes == args.episodes
                    runs[mode].append(seconds)
                    merges[mode].append(report.summary["merge_s"])
                    if mode in summaries:
                        summaries[mode].append(report.summary)
                    shutil.rmtree(root, ignore_errors=True)
                    print(f"{env_id} {mode}: {args.episodes / seconds:.1f} trajectories/s")
            med = {k: statistics.median(v) for k, v in runs.items()}
            s = summaries["one_process_1_thread"][-1]
            out[env_id] = {
                "episodes": args.episodes,
                "shards": args.shards,
                "level": args.level,
                "seconds": runs,
                "merge_seconds": merges,
                "trajectories_per_s": {k: args.episodes / v for k, v in med.items()},
                "ray_speedup": med["one_process"] / med["ray"],
                "ray_speedup_over_1_thread": med["one_process_1_thread"] / med["ray"],
                "per_episode_s": {mode: _costs(v[-1]) for mode, v in summaries.items()},
                "write_over_plan": s["write_s"] / s["plan_s"],
                "write_and_merge_over_plan": (s["write_s"] + s["merge_s"]) / s["plan_s"],
                "write_over_plan_and_rollout": s["write_s"] / (s["plan_s"] + s["rollout_s"]),
                "plan_status": s["status"],
                "expert_success": s["success_rate"],
                "load_1min": [load_before, _load()],
                "torch_threads_one_process": torch.get_num_threads(),
            }
    finally:
        ray.shutdown()
    return out


def _resume(args) -> dict:
    root = Path(tempfile.mkdtemp(prefix="torchplan-resume-"))
    dataset_id = "bench/resume-v0"
    cmd = [
        sys.executable, "-m", "torchplan", "data", "generate", "--env", "torchplan/Maze2D-v0",
        "--episodes", str(args.resume_episodes), "--shards", str(args.resume_shards),
        "--dataset-id", dataset_id, "--out", str(root), "--no-progress",
    ]  # fmt: skip
    if args.no_ray:
        cmd.append("--no-ray")
    shards = root / "bench" / "resume-v0" / ".shards"
    load_before = _load()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    half = args.resume_shards // 2
    while _written(shards) < half and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate()
    first_s = time.perf_counter() - t0
    written = _written(shards)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    second_s = time.perf_counter() - t0
    result = {
        "episodes": args.resume_episodes,
        "shards": args.resume_shards,
        "interrupted_rc": proc.returncode,
        "shards_written_before_interrupt": written,
        "first_run_s": first_s,
        "resumed_run_s": second_s,
        "resumed_rc": done.returncode,
        "resumed_output": done.stdout.strip().splitlines()[:1],
        "load_1min": [load_before, _load()],
        "ray": not args.no_ray,
    }
    if done.returncode == 0:
        from torchplan.data._minari import episode_metadata, load_dataset

        dataset = load_dataset(root, dataset_id)
        metas = episode_metadata(dataset, range(dataset.total_episodes))
        index = [m["index"] for m in metas]
        seeds = [m["seed"] for m in metas]
        expect = list(range(args.resume_episodes))
        result.update(
            total_episodes=dataset.total_episodes,
            every_index_once=sorted(index) == expect and len(set(index)) == len(index),
            every_seed_once=sorted(seeds) == expect and len(set(seeds)) == len(seeds),
        )
    else:
        result["stderr"] = (err + done.stderr)[-2000:]
    shutil.rmtree(root, ignore_errors=True)
    return result


def main(argv: list[str] | None = None, prog: str = "torchplan data bench") -> int:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("--sections", default="speed,resume", help="comma-separated: speed, resume")
    p.add_argument("--envs", default=",".join(ENVS), help="comma-separated environment ids")
    p.add_argument("--level", type=int, default=0, help="the task level of the speed section")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--shards", type=int, default=8)
    p.add_argument("--workers", type=int, default=2, help="CPUs of the local Ray cluster")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume-episodes", type=int, default=10_000)
    p.add_argument("--resume-shards", type=int, default=20)
    p.add_argument("--no-ray", action="store_true", help="resume section in one process")
    p.add_argument("--out", default="bench_out/data.json")
    args = p.parse_args(argv)
    from torchplan.data._extras import require

    require("minari", "h5py", "ray")
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = set(sections) - {"speed", "resume"}
    if unknown:
        print(f"{prog}: unknown section(s) {sorted(unknown)}", file=sys.stderr)
        return 2
    results: dict = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "argv": argv if argv is not None else sys.argv[1:],
    }
    if "speed" in sections:
        results["speed"] = _speed(args)
    if "resume" in sections:
        results["resume"] = _resume(args)
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2))
    for env_id, r in results.get("speed", {}).items():
        t = r["trajectories_per_s"]
        print(
            f"{env_id}: one process {t['one_process']:.1f}/s (1 thread "
            f"{t['one_process_1_thread']:.1f}/s), Ray x{args.workers} {t['ray']:.1f}/s "
            f"(x{r['ray_speedup']:.2f}, x{r['ray_speedup_over_1_thread']:.2f} over 1 thread); "
            f"write/plan {r['write_over_plan']:.3f} (with the merge "
            f"{r['write_and_merge_over_plan']:.3f})"
        )
    if "resume" in results:
        r = results["resume"]
        print(
            f"resume: {r['shards_written_before_interrupt']}/{r['shards']} shards before the "
            f"interrupt; every episode once: {r.get('every_index_once')}"
        )
    print(f"wrote {path}")
    return 0


def _written(shards) -> int:
    """How many shards are renamed into place (not counting the temporary folders)."""
    return sum(".tmp-" not in p.parent.name for p in shards.glob("shard-*-of-*/shard.json"))
