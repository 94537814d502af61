"""``torchplan bench cuda``: the device check, one script for a machine with a GPU.

Runs the CUDA-marked tests, then times on the device, each with its peak memory
(``torch.cuda.max_memory_allocated``):

- ``knn``: all-kNN (k = 15) of 1M uniform 7-D points, ``LSHIndex`` against ``knn_brute``
  (recall of LSH against it) and faiss GPU when installed;
- ``is_valid``: collision checks of 1M Panda configurations in a MotionBenchMaker scene;
- ``mbm``: every MotionBenchMaker problem planned in one ``plan_batch`` call;
- ``env``: steps per second of the native vector environments at 4,096 and 65,536
  environments (sync-free configuration: ``check_actions=False``).

Sized to finish in under 8 minutes on one GPU. ``--device cpu --small`` runs the same
sections at toy sizes (a check that the script works, not a measurement). Without CUDA and
without ``--device cpu`` it says so and exits with status 2.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from torchplan._report import machine_info, sync, write_json

__all__ = ["main"]

_FULL = {
    "knn_points": 1_000_000,
    "checks": 1_000_000,
    "problems": None,
    "samples": None,  # the PRM defaults
    "plan_seconds": 60.0,  # time limit of the batch's planning call: bounds the section
    "envs": (4096, 65536),
}
_SMALL = {
    "knn_points": 3000,
    "checks": 2000,
    "problems": 2,
    "samples": 256,
    "plan_seconds": 2.0,
    "envs": (4, 16),
}
_ENV_IDS = ("torchplan/Maze2D-v0", "torchplan/PianoMover-v0", "torchplan/PandaReach-v0")


def _peak_reset(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)


def _peak_mb(device: str) -> float | None:
    if torch.device(device).type != "cuda":
        return None
    return torch.cuda.max_memory_allocated(device) / 2**20


def _timed(fn: Callable[[], Any], device: str, repeat: int) -> tuple[Any, float]:
    """fn's last result and the median wall time of ``repeat`` calls after one warm-up."""
    out = fn()
    sync(device)
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        sync(device)
        times.append(time.perf_counter() - start)
    return out, statistics.median(times)


def section_knn(device: str, sizes: dict, repeat: int) -> dict:
    from torchplan.knn import knn_brute
    from torchplan.knn.lsh import LSHIndex

    n, k = sizes["knn_points"], 15
    gen = torch.Generator(device=device).manual_seed(0)
    points = torch.rand(n, 7, generator=gen, device=device)
    out: dict[str, Any] = {"points": n, "dim": 7, "k": k}
    _peak_reset(device)
    index = LSHIndex(points)
    lsh, t_lsh = _timed(lambda: index.all_knn(k), device, repeat)
    out.update(lsh_s=t_lsh, lsh_peak_mb=_peak_mb(device))
    _peak_reset(device)
    exact, t_brute = _timed(lambda: knn_brute(points, k), device, 1)
    out.update(brute_s=t_brute, brute_peak_mb=_peak_mb(device), speedup=t_brute / t_lsh)
    hits = (lsh.idx[:, :, None] == exact.idx[:, None, :]).any(2)
    out["lsh_recall"] = float(hits.float().mean())
    if torch.device(device).type == "cuda" and importlib.util.find_spec("faiss") is not None:
        out["faiss"] = _faiss_gpu(points, k, exact.idx)
    return out


def _faiss_gpu(points: torch.Tensor, k: int, exact_idx: torch.Tensor) -> dict:
    import faiss  # optional

    if not hasattr(faiss, "StandardGpuResources"):
        return {"skipped": "faiss has no GPU support"}
    x = points.cpu().numpy()
    res = faiss.StandardGpuResources()
    index = faiss.GpuIndexFlatL2(res, x.shape[1])
    index.add(x)
    start = time.perf_counter()
    _, idx = index.search(x, k + 1)
    seconds = time.perf_counter() - start
    found = torch.from_numpy(idx[:, 1:]).to(exact_idx.device)
    recall = float((found[:, :, None] == exact_idx[:, None, :]).any(2).float().mean())
    return {"flat_s": seconds, "recall": recall}


def section_is_valid(device: str, sizes: dict, repeat: int) -> dict:
    import torchplan as tp
    from torchplan.scenes import mbm_problems

    problem = mbm_problems()[0].load(device=device, dtype=torch.float32)
    checker = tp.CollisionChecker(problem.robot, problem.world)
    gen = torch.Generator(device=device).manual_seed(0)
    q = problem.robot.sample(sizes["checks"], generator=gen)
    _peak_reset(device)
    valid, seconds = _timed(lambda: checker.is_valid(q), device, repeat)
    return {
        "problem": problem.name,
        "configurations": q.shape[0],
        "seconds": seconds,
        "per_s": q.shape[0] / seconds,
        "valid_share": float(valid.float().mean()),
        "peak_mb": _peak_mb(device),
    }


def section_mbm(device: str, sizes: dict, repeat: int) -> dict:
    from torchplan.planners import PRMConfig, plan_batch
    from torchplan.scenes import mbm_problems

    entries = mbm_problems()
    if sizes["problems"] is not None:
        entries = entries[: sizes["problems"]]
    problems = [e.load(device=device, dtype=torch.float32) for e in entries]
    options: dict[str, Any] = {"seed": 0, "time_limit": sizes["plan_seconds"]}
    if sizes["samples"] is not None:
        options["num_samples"] = sizes["samples"]
    config = PRMConfig(**options)
    _peak_reset(device)
    result, seconds = _timed(lambda: plan_batch(problems, config=config), device, 1)
    return {
        "problems": len(problems),
        "seconds": seconds,
        "solved": int(result.success.sum()),
        "peak_mb": _peak_mb(device),
    }


def section_env(device: str, sizes: dict, repeat: int, seconds: float) -> list[dict]:
    from torchplan.bench.env import native_steps_per_second

    rows = []
    for env_id in _ENV_IDS:
        for n in sizes["envs"]:
            _peak_reset(device)
            r = native_steps_per_second(env_id, n, device, seconds, check_actions=False)
            rows.append({"env": env_id, "num_envs": n, **r, "peak_mb": _peak_mb(device)})
    return rows


def run_cuda_tests(timeout: float) -> dict:
    """The CUDA-marked tests, in a child process (their output goes to this one's)."""
    root = Path(__file__).resolve().parents[2]
    if not (root / "tests" / "conftest.py").is_file():
        return {"skipped": f"no test folder beside the package ({root / 'tests'})"}
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "cuda", "-p", "no:cacheprovider", "tests"]
    start = time.perf_counter()
    try:
        code = subprocess.run(cmd, cwd=root, timeout=timeout, check=False).returncode
    except subprocess.TimeoutExpired:
        return {"returncode": None, "timed_out": True, "seconds": timeout}
    return {"returncode": code, "seconds": time.perf_counter() - start}


def _parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda", help="torch device (default cuda)")
    p.add_argument("--small", action="store_true", help="toy sizes: a check of the script")
    p.add_argument("--no-tests", action="store_true", help="skip the CUDA-marked tests")
    p.add_argument("--tests-timeout", type=float, default=180.0, help="seconds for the tests")
    p.add_argument("--sections", default="knn,is_valid,mbm,env", help="comma-separated list")
    p.add_argument("--repeat", type=int, default=3, help="timed calls per measurement")
    p.add_argument("--env-seconds", type=float, default=2.0, help="seconds per env timing")
    p.add_argument("--out", default="results/cuda.json", help="JSON report path")
    return p


def main(argv: list[str] | None = None, prog: str = "torchplan bench cuda") -> int:
    args = _parser(prog).parse_args(argv)
    try:
        device = torch.device(args.device)
    except (RuntimeError, TypeError):
        print(f"{prog}: --device: not a torch device: {args.device!r}", file=sys.stderr)
        return 2
    if device.type == "cuda" and not torch.cuda.is_available():
        print(
            f"{prog}: no CUDA device is available (torch {torch.__version__}, "
            f"CUDA build {torch.version.cuda}); run on a machine with a GPU, or pass "
            "--device cpu --small to check the script",
            file=sys.stderr,
        )
        return 2
    name = str(device)
    sizes = _SMALL if args.small else _FULL
    wanted = [s.strip() for s in args.sections.split(",") if s.strip()]
    known = {"knn", "is_valid", "mbm", "env"}
    if set(wanted) - known:
        print(f"{prog}: --sections: unknown {sorted(set(wanted) - known)}", file=sys.stderr)
        return 2
    report: dict[str, Any] = {"machine": machine_info(name), "small": args.small, "sections": {}}
    if not args.no_tests and device.type == "cuda":
        report["cuda_tests"] = run_cuda_tests(args.tests_timeout)
    failed = bool(report.get("cuda_tests", {}).get("returncode"))
    runners = {
        "knn": lambda: section_knn(name, sizes, args.repeat),
        "is_valid": lambda: section_is_valid(name, sizes, args.repeat),
        "mbm": lambda: section_mbm(name, sizes, args.repeat),
        "env": lambda: section_env(name, sizes, args.repeat, args.env_seconds),
    }
    for section in wanted:
        start = time.perf_counter()
        try:
            result = runners[section]()
        except Exception as exc:  # one failing section must not lose the others' numbers
            result, failed = {"error": f"{type(exc).__name__}: {exc}"}, True
        report["sections"][section] = result
        print(f"{section} ({time.perf_counter() - start:.1f} s): {result}", flush=True)
        write_json(args.out, report)
    write_json(args.out, report)
    print(f"wrote {args.out}")
    return 1 if failed else 0
