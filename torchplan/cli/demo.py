"""``torchplan demo``: the piano mover's problem with the paper's settings (50,000 samples,
k = 15), planned by the lazy and the non-lazy PRM. Prints the time split of the paper's Table I
(sampling, collision, kNN, local planning, search) for both, and draws the path.

Needs nothing but the package: the piano and its apartment are built in code.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

__all__ = ["main"]

# the paper's Table I, piano, 50,000 samples, LSH GPU PRM on a GTX 285 (ms)
PAPER_PIANO = {"lazy": (169, 371), "non-lazy": (169, 771)}


def _parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Plan the piano mover's problem (the paper's Table I setting) with the lazy "
        "and non-lazy PRM; print the time split; write a picture of the path.",
    )
    p.add_argument("--samples", type=int, default=50_000, help="samples (default 50000)")
    p.add_argument("--k", type=int, default=15, help="neighbours per milestone (default 15)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument(
        "--modes", default="lazy,non-lazy", help="comma-separated: lazy, non-lazy (default both)"
    )
    p.add_argument(
        "--time-limit", type=float, default=600.0, help="seconds per plan call (default 600)"
    )
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--out", default="torchplan_demo.png", help="PNG of the path")
    p.add_argument("--json", default=None, help="also write the results as JSON here")
    p.add_argument(
        "--quick",
        action="store_true",
        help="a fast smoke run: 3000 samples (may not solve; for tests)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def main(argv: list[str] | None = None, prog: str = "torchplan demo") -> int:
    args = _parser(prog).parse_args(argv)
    import torchplan as tp
    from torchplan._report import format_table, machine_info
    from torchplan.cli.plan import warm_checker
    from torchplan.errors import InputError

    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in ("lazy", "non-lazy")]
    if bad or not modes:
        print(
            f"{prog}: --modes: expected lazy and/or non-lazy, got {args.modes!r}", file=sys.stderr
        )
        return 2
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"{prog}: --device {args.device}: CUDA is not available here", file=sys.stderr)
        return 2
    samples = 3000 if args.quick else args.samples
    try:
        t0 = time.perf_counter()
        problem = tp.scenes.load("piano", device=args.device)
        configs = {
            m: tp.PRMConfig(
                num_samples=samples,
                k=args.k,
                lazy=(m == "lazy"),
                seed=args.seed,
                time_limit=args.time_limit,
                max_samples=samples,
            )
            for m in modes
        }
        setup = time.perf_counter() - t0
        grid = warm_checker(problem)
    except InputError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2

    info = machine_info(args.device)
    print(f"torchplan demo: {problem.description}")
    print(
        f"  {problem.robot.num_spheres} spheres on the piano, {problem.world.cuboids.shape[-2]}"
        f" boxes in the world; {samples} samples, k = {args.k}, seed {args.seed}"
    )
    print(
        f"  {info['device']}, {info['torch_threads']} torch threads, torch {info['torch']}; "
        f"scene built in {setup:.2f} s, checker and its world grid in {grid:.2f} s (not timed "
        "below)"
    )
    rows, results = _run_modes(problem, configs, modes, samples, not args.no_progress)
    print()
    print(
        "Time split (the paper's Table I columns: sampling, collision, knn, local planning, "
        "search; then ours):"
    )
    print(format_table(rows))
    print()
    _print_outcomes(results, modes)

    shown = next((results[m] for m in modes if results[m][2]), None)
    out = Path(args.out)
    title = f"piano mover's problem: {samples} samples, k = {args.k}"
    if shown is not None:
        title += f", {shown[1].shape[0]} waypoints"
        tp.scenes.plot_path(problem, shown[1], out, title=title)
    else:
        tp.scenes.plot_path(problem, [], out, title=title + " (not solved)")
    print(f"picture: {out}")
    if args.json:
        from torchplan._report import write_json

        write_json(
            args.json,
            {
                "machine": info,
                "samples": samples,
                "k": args.k,
                "seed": args.seed,
                "rows": rows,
                "paths": {m: results[m][1].tolist() for m in modes},
                "valid": {m: results[m][3] for m in modes},
            },
        )
    if any(results[m][2] and not results[m][3] for m in modes):
        print(f"{prog}: a returned path failed the finer check", file=sys.stderr)
        return 1
    return 0


def _run_modes(problem, configs, modes, samples, progress):
    """Plan with each mode; a table row per mode and (result, path, ok, valid, wall, checked)."""
    from torchplan.cli.plan import PHASES, ms, run_prm

    rows, results = [], {}
    for mode in modes:
        result, checked, wall = run_prm(
            problem, configs[mode], progress=progress, desc=f"{mode} PRM, {samples} samples"
        )
        ok = bool(result.success.reshape(-1)[0])
        path = result.paths()[0]
        valid = problem.path_is_valid(path) if ok else False
        results[mode] = (result, path, ok, valid, wall, checked)
        row = {"mode": mode, "solved": "yes" if ok else "no"}
        for key in PHASES:
            row[key.replace("local_planning", "local plan") + " ms"] = ms(result.timings[key])
        row["total ms"] = ms(result.timings["total"])
        row["milestones"] = result.info.get("milestones", 0)
        row["edges"] = result.info.get("edges", 0)
        row["states checked"] = checked
        rows.append(row)
    return rows, results


def _print_outcomes(results, modes) -> None:
    for mode in modes:
        result, path, ok, valid, _, _ = results[mode]
        if ok:
            print(
                f"{mode:>8}: solved, {path.shape[0]} waypoints, cost {float(result.cost):.3f}, "
                f"valid at a finer resolution: {'yes' if valid else 'NO'}"
            )
        else:
            print(f"{mode:>8}: {result.messages[0]}")
    print(
        "   paper: LSH GPU PRM on a GTX 285, piano 50,000 samples: "
        + ", ".join(f"{m} {t} ms (knn {k} ms)" for m, (k, t) in PAPER_PIANO.items())
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
