"""``torchplan bench env``: steps per second of the native batched environments.

For each registered environment and each number of environments N, random actions are stepped
through (a) the native :class:`torchplan.envs.PlanningVectorEnv` (``gymnasium.make_vec``'s
default for these ids: one batch of tensors, one clearance call per step) and (b)
``gymnasium.vector.SyncVectorEnv`` over N single environments (``make_vec(...,
vectorization_mode="sync")``, the generic way), both with same-step autoreset, in the same
process. Steps per second count environment steps (N per vector step), autoresets included.
With CUDA, the native environment is also timed on the GPU.

The target checked: native >= 50x SyncVectorEnv at N = 1024 (CPU).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from torchplan._report import (
    format_table,
    machine_info,
    peak_gpu_mb,
    reset_peak_gpu,
    sync,
    write_json,
)

__all__ = ["main", "native_steps_per_second", "sync_steps_per_second"]

ENV_IDS = ("torchplan/PandaReach-v0", "torchplan/Maze2D-v0", "torchplan/PianoMover-v0")
SIZES = (1, 64, 1024, 4096)
TARGET_SPEEDUP = 50.0


def native_steps_per_second(
    env_id: str, num_envs: int, device: str, seconds: float, seed: int = 0, **kwargs: Any
) -> dict[str, float]:
    """Steps/s of the native batch: warm-up steps, then as many as fit in ``seconds``."""
    import torchplan.envs  # noqa: F401  (registers the environments)

    env = gym.make_vec(env_id, num_envs=num_envs, device=device, **kwargs)
    env.reset(seed=seed)
    gen = torch.Generator(device=device).manual_seed(seed)
    shape = (num_envs, env.unwrapped.core.dof)

    def actions() -> torch.Tensor:
        return torch.rand(shape, generator=gen, device=device) * 2 - 1

    for _ in range(3):
        env.step(actions())
    sync(device)
    reset_peak_gpu(device)
    steps, start = 0, time.perf_counter()
    while True:
        env.step(actions())
        steps += 1
        sync(device)
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and steps >= 3:
            break
    peak = peak_gpu_mb(device)
    env.close()
    return {
        "steps_per_s": num_envs * steps / elapsed,
        "vector_steps": steps,
        "seconds": elapsed,
        "peak_gpu_mb": peak,
    }


def sync_steps_per_second(
    env_id: str, num_envs: int, seconds: float, seed: int = 0, **kwargs: Any
) -> dict[str, float]:
    """Steps/s of gymnasium's SyncVectorEnv over ``num_envs`` single environments (numpy)."""
    import torchplan.envs  # noqa: F401  (registers the environments)

    t0 = time.perf_counter()
    env = gym.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
        **kwargs,
    )
    env.reset(seed=seed)
    build = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    shape = env.action_space.shape
    env.step(rng.uniform(-1, 1, shape).astype(np.float32))
    steps, start = 0, time.perf_counter()
    while True:
        env.step(rng.uniform(-1, 1, shape).astype(np.float32))
        steps += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and steps >= 2:
            break
    env.close()
    return {
        "steps_per_s": num_envs * steps / elapsed,
        "vector_steps": steps,
        "seconds": elapsed,
        "build_s": build,
    }


def main(argv: list[str] | None = None, prog: str = "torchplan bench env") -> int:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", default=",".join(ENV_IDS), help="comma-separated env ids")
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)), help="numbers of envs")
    parser.add_argument("--seconds", type=float, default=1.5, help="timed seconds per cell")
    parser.add_argument("--sync-max", type=int, default=4096, help="largest N for SyncVectorEnv")
    parser.add_argument("--level", type=int, default=1, help="task level of every environment")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    parser.add_argument("--quick", action="store_true", help="small sizes and short cells")
    parser.add_argument("--out", default="bench_out/env.json", help="JSON output path")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    env_ids = [e.strip() for e in args.envs.split(",") if e.strip()]
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    seconds = args.seconds
    if args.quick:
        sizes, seconds = [s for s in sizes if s <= 64] or [1], 0.2
    cuda = torch.cuda.is_available()
    kwargs = {"level": args.level}
    rows: list[dict[str, Any]] = []
    for env_id in env_ids:
        for n in sizes:
            native = native_steps_per_second(env_id, n, "cpu", seconds, **kwargs)
            row: dict[str, Any] = {
                "env": env_id.split("/")[-1],
                "num_envs": n,
                "native_cpu_steps_s": native["steps_per_s"],
            }
            if n <= args.sync_max:
                synced = sync_steps_per_second(env_id, n, seconds, **kwargs)
                row["sync_cpu_steps_s"] = synced["steps_per_s"]
                row["speedup"] = native["steps_per_s"] / synced["steps_per_s"]
            else:
                row["sync_cpu_steps_s"] = row["speedup"] = None
            if cuda:
                gpu = native_steps_per_second(env_id, n, "cuda", seconds, **kwargs)
                row["native_cuda_steps_s"] = gpu["steps_per_s"]
                row["cuda_peak_mb"] = gpu["peak_gpu_mb"]
            rows.append(row)
            print(format_table([row]).splitlines()[-1], flush=True)
    columns = ["env", "num_envs", "native_cpu_steps_s", "sync_cpu_steps_s", "speedup"]
    if cuda:
        columns += ["native_cuda_steps_s", "cuda_peak_mb"]
    print()
    print(format_table(rows, columns))
    target_rows = [r for r in rows if r["num_envs"] == 1024 and r.get("speedup")]
    verdicts = []
    for r in target_rows:
        ok = r["speedup"] >= TARGET_SPEEDUP
        verdicts.append(ok)
        verdict = "reached" if ok else "NOT reached"
        print(f"target {r['env']} @1024: {r['speedup']:.1f}x >= {TARGET_SPEEDUP:.0f}x: {verdict}")
    report = {
        "machine": machine_info("cuda" if cuda else "cpu"),
        "settings": {"seconds": seconds, "level": args.level, "sizes": sizes},
        "rows": rows,
        "target": {
            "speedup_at_1024": TARGET_SPEEDUP,
            "reached": all(verdicts) if verdicts else None,
        },
    }
    path = write_json(args.out, report)
    print(f"wrote {path}")
    return 0
