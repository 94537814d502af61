"""A Panda among shelves and boxes: MotionBenchMaker problems planned one by one and all at once.

Loads problems of the MotionBenchMaker benchmark (MoveIt scene + joint-goal request files, from
the shared data folder: set ``TORCHPLAN_SHARED``) for the built-in Panda with
``tp.scenes.load_mbm``, plans each with a lazy PRM, checks every path again at a finer
resolution, then plans them together with ``tp.plan_batch`` (one call, different worlds), and
draws the first path.

    python examples/03_plan_panda_mbm.py             # the first problem of each scenario
    python examples/03_plan_panda_mbm.py --fast      # three problems (what the test runs)
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

import torchplan as tp


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast", action="store_true", help="three problems instead of seven")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--out", default="panda_path.png", help="PNG of the first path")
    args = parser.parse_args(argv)

    try:
        entries = tp.scenes.mbm_problems()  # all 350 shared problems, sorted by name
    except tp.scenes.ProblemError as exc:
        print(exc, file=sys.stderr)
        raise SystemExit(2) from None
    firsts = [e for e in entries if e.index == 1]
    if args.fast:
        firsts = [
            e
            for e in firsts
            if e.scenario in ("box_panda", "bookshelf_thin_panda", "table_pick_panda")
        ]
    problems = [e.load(device=args.device) for e in firsts]
    # starts or goals that touch an obstacle with the built-in Panda's conservative spheres
    # cannot be planned for; the planner would say so, here we leave them out up front
    ok = [bool(p.is_valid(torch.stack([p.start, p.goal])).all()) for p in problems]
    problems = [p for p, good in zip(problems, ok) if good]

    config = tp.PRMConfig(seed=0, time_limit=30)  # the defaults: 4096 samples, k = 15, lazy
    rows = []
    for p in problems:
        t0 = time.perf_counter()
        result = p.prm(config).plan(p.start, p.goal)
        seconds = time.perf_counter() - t0
        solved = bool(result.success)
        path = result.paths()[0]
        rows.append(
            {
                "problem": p.name,
                "solved": solved,
                "seconds": round(seconds, 3),
                "waypoints": int(path.shape[0]),
                "valid": p.path_is_valid(path) if solved else False,
                "path": path,
            }
        )
        print(
            f"{p.name:<28} solved {solved}  {seconds:6.3f} s  {path.shape[0]:3d} waypoints  "
            f"valid at a finer resolution: {rows[-1]['valid']}"
        )

    t0 = time.perf_counter()
    batch = tp.plan_batch(problems, config=config)  # P worlds stacked, one roadmap search
    batch_seconds = time.perf_counter() - t0
    batch_valid = [
        p.path_is_valid(path) if good else False
        for p, path, good in zip(problems, batch.paths(), batch.success.tolist())
    ]
    print(
        f"plan_batch of {len(problems)} problems: solved {int(batch.success.sum())}/"
        f"{len(problems)} in {batch_seconds:.2f} s, all paths valid: {all(batch_valid)}"
    )

    first = next((r for r in rows if r["solved"]), None)
    picture = None
    if first is not None:
        problem = problems[rows.index(first)]
        picture = tp.scenes.plot_path(problem, first["path"], args.out)
        print(f"picture: {picture}")
    return {
        "rows": [{k: v for k, v in r.items() if k != "path"} for r in rows],
        "skipped": [e.name for e, good in zip(firsts, ok) if not good],
        "batch_solved": batch.success.tolist(),
        "batch_valid": batch_valid,
        "batch_seconds": batch_seconds,
        "picture": str(picture) if picture else None,
    }


if __name__ == "__main__":
    main()
