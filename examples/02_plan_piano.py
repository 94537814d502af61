"""The piano mover's problem: a lazy PRM carries a grand piano through two doors of an apartment.

Builds the built-in problem (``tp.scenes.piano()``: the piano's spheres and the apartment's boxes
are made in code), plans with the paper's settings (50,000 samples, k = 15), checks the path
again at a finer resolution, answers a second query on the same roadmap (built once, queried
many times), saves the roadmap, and draws the path.

    python examples/02_plan_piano.py                 # 50,000 samples
    python examples/02_plan_piano.py --fast          # 20,000 samples (what the test runs)
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

import torchplan as tp


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast", action="store_true", help="20,000 samples instead of 50,000")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--out", default="piano_path.png", help="PNG of the path")
    args = parser.parse_args(argv)
    samples = 20_000 if args.fast else 50_000

    problem = tp.scenes.piano(device=args.device)
    print(problem)
    config = tp.PRMConfig(num_samples=samples, k=15, lazy=True, seed=0, time_limit=600)
    prm = problem.prm(config)  # tp.PRM(problem.checker(), config) plans the same

    t0 = time.perf_counter()
    result = prm.plan(problem.start, problem.goal)
    seconds = time.perf_counter() - t0
    solved = bool(result.success)
    path = result.paths()[0]  # (L, 6): x, y, z, yaw, pitch, roll
    valid = problem.path_is_valid(path) if solved else False
    print(
        f"solved: {solved} in {seconds:.2f} s, {path.shape[0]} waypoints, "
        f"valid at a finer resolution: {valid}"
    )
    print("time split (s):", {k: round(v, 3) for k, v in result.timings.items()})

    # the roadmap stays: the way back is a second query on it, much cheaper than the first
    t0 = time.perf_counter()
    back = prm.plan(problem.goal, problem.start)
    back_seconds = time.perf_counter() - t0
    print(f"way back on the same roadmap: solved {bool(back.success)} in {back_seconds:.2f} s")

    with tempfile.TemporaryDirectory() as tmp:
        saved = Path(tmp) / "piano_roadmap.pt"
        prm.save(saved)
        again = tp.PRM.load(saved, problem.validity_fn())
        print(f"saved and reloaded the roadmap: {again.num_milestones} milestones")

    picture = tp.scenes.plot_path(
        problem,
        [path] if solved else [],
        args.out,
        title=f"piano mover's problem: {samples} samples, k = 15",
    )
    print(f"picture: {picture}")
    return {
        "solved": solved,
        "valid": valid,
        "seconds": seconds,
        "back_solved": bool(back.success),
        "back_seconds": back_seconds,
        "milestones": prm.num_milestones,
        "reloaded_milestones": again.num_milestones,
        "picture": str(picture),
    }


if __name__ == "__main__":
    main()
