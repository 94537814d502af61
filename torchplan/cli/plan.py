"""``torchplan plan PROBLEM``: plan a built-in problem or a problem file, print the path and the
time split, and draw the path into a PNG.

PROBLEM is a built-in name (``piano``, ``helicopter``, ``disc2d``), ``ompl2d`` or a shared
MotionBenchMaker problem (``box/1``; these need the shared data, ``$TORCHPLAN_SHARED``), a
MoveIt ``sceneNNNN.yaml`` (with ``requestNNNN.yaml`` beside it or ``--request``), an OMPL
disc obstacle ``.txt`` file, or an OMPL.app ``.cfg`` problem (``--scale`` for its units). See
``tp.scenes.load``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from torchplan.planners.prm_config import TIMING_KEYS

__all__ = ["PHASES", "CountingValidity", "main", "ms", "phase_table", "run_prm", "warm_checker"]

PHASES = TIMING_KEYS[:-1]  # every timed phase, without the total


class CountingValidity:
    """A validity function that counts the configurations it checks and shows them on a
    progress bar (stderr), so a long roadmap build shows that it moves. Answers unchanged."""

    def __init__(self, fn, *, desc: str = "checking", enabled: bool = True) -> None:
        self.fn, self.checked, self.bar = fn, 0, None
        if enabled:
            try:
                from tqdm.auto import tqdm

                self.bar = tqdm(
                    desc=desc,
                    unit=" states",
                    unit_scale=True,
                    leave=False,
                    file=sys.stderr,
                    mininterval=0.5,
                )
            except ImportError:  # pragma: no cover
                self.bar = None

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        out = self.fn(q)
        n = int(q.shape[:-1].numel())
        self.checked += n
        if self.bar is not None:
            self.bar.update(n)
        return out

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def ms(seconds: float) -> float | int:
    """Milliseconds for a table cell: whole numbers from 100 ms up, one decimal below."""
    value = 1e3 * seconds
    return round(value) if value >= 100 else round(value, 1)


def warm_checker(problem, samples: int = 2048) -> float:
    """Build the problem's checker and its broad-phase world grid with one large call, so that
    timed runs measure planning only; returns the seconds taken."""
    t0 = time.perf_counter()
    space = problem.config_space()
    q = space.sample(torch.arange(samples, device=space.device), seed=987_654)
    problem.is_valid(q)
    if space.device.type == "cuda":
        torch.cuda.synchronize(space.device)
    return time.perf_counter() - t0


def phase_table(rows: dict[str, dict[str, float]]) -> str:
    """A table of time splits in ms: one row per run (name -> PlanResult.timings)."""
    from torchplan._report import format_table

    out = []
    for name, timings in rows.items():
        row = {"run": name}
        for key in (*PHASES, "total"):
            row[key.replace("local_planning", "local plan") + " ms"] = ms(timings.get(key, 0.0))
        out.append(row)
    return format_table(out)


def run_prm(problem, config, *, progress: bool = True, desc: str = "PRM", margin: float = 0.0):
    """Plan ``problem``'s queries with a fresh PRM (obstacles inflated by ``margin`` m).

    Returns (PlanResult, configurations checked, wall seconds)."""
    counter = CountingValidity(problem.validity_fn(margin), desc=desc, enabled=progress)
    try:
        prm = problem.prm(config, validity=counter)
        t0 = time.perf_counter()
        result = prm.plan(problem.start, problem.goal)
        wall = time.perf_counter() - t0
    finally:
        counter.close()
    return result, counter.checked, wall


def _parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Plan a problem with torchplan's PRM; print the path and the time split; "
        "write a PNG of the path.",
    )
    p.add_argument(
        "problem",
        help="piano | helicopter | disc2d | ompl2d | box/1 | "
        "path/to/sceneNNNN.yaml | path/to/circle_obstacles.txt | path/to/problem.cfg",
    )
    p.add_argument(
        "--request",
        help="the MotionPlanRequest YAML of a scene file, or the query "
        "file of a disc obstacle file",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=None,
        help="samples of the first round (default: 50000 piano, 10000 helicopter, 4096 otherwise)",
    )
    p.add_argument("--k", type=int, default=15, help="neighbours per milestone (default 15)")
    lazy = p.add_mutually_exclusive_group()
    lazy.add_argument(
        "--lazy",
        dest="lazy",
        action="store_true",
        default=True,
        help="lazy PRM: check edges only on found paths (default)",
    )
    lazy.add_argument(
        "--no-lazy",
        dest="lazy",
        action="store_false",
        help="check every roadmap edge while building",
    )
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument(
        "--time-limit",
        type=float,
        default=120.0,
        help="seconds for the whole plan call (default 120)",
    )
    p.add_argument("--knn", choices=("auto", "lsh", "exact"), default="auto")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--out", default=None, help="PNG to write (default: PROBLEM_path.png)")
    p.add_argument("--no-plot", action="store_true", help="do not write a PNG")
    p.add_argument("--json", default=None, help="also write the result summary as JSON here")
    p.add_argument(
        "--margin",
        type=float,
        default=0.0,
        help="plan against obstacles inflated by this many metres (default 0); the finer "
        "check of the returned paths uses the plain obstacles",
    )
    p.add_argument(
        "--robot-radius",
        type=float,
        default=None,
        help="disc worlds: the disc robot's radius (default 0, a point)",
    )
    p.add_argument(
        "--scale",
        type=float,
        default=None,
        help="OMPL.app .cfg problems: metres per file unit (default 1; 0.0254 for inches)",
    )
    p.add_argument(
        "--grid-resolution",
        type=float,
        default=None,
        help="OMPL.app .cfg problems: the world's distance grid spacing in metres (default: "
        "the world's longest side / 600)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


_DEFAULT_SAMPLES = {"piano": 50_000, "helicopter": 10_000}


def _safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def main(argv: list[str] | None = None, prog: str = "torchplan plan") -> int:
    args = _parser(prog).parse_args(argv)
    import torchplan as tp
    from torchplan.errors import InputError

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"{prog}: --device {args.device}: CUDA is not available here", file=sys.stderr)
        return 2
    kwargs = {"device": args.device}
    if args.robot_radius is not None:
        kwargs["robot_radius"] = args.robot_radius
    if str(args.problem).lower().endswith(".cfg"):
        if args.scale is not None:
            kwargs["scale"] = args.scale
        if args.grid_resolution is not None:
            kwargs["grid_resolution"] = args.grid_resolution
    try:
        problem = tp.scenes.load(args.problem, args.request, **kwargs)
        samples = args.samples or _DEFAULT_SAMPLES.get(problem.name, 4096)
        problem.validity_fn(args.margin)  # a bad margin fails here, with its message
        config = tp.PRMConfig(
            num_samples=samples,
            k=args.k,
            lazy=args.lazy,
            seed=args.seed,
            time_limit=args.time_limit,
            knn=args.knn,
        )
    except (InputError, TypeError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2

    mode = "lazy PRM" if args.lazy else "PRM"
    print(f"problem  {problem.name}: {problem.description}")
    what = (
        f"{problem.robot.num_spheres} robot spheres, world {problem.world}"
        if problem.robot is not None
        else f"{problem.space}"
    )
    print(f"         {problem.dof} DOF, {problem.num_queries} queries, {what}")
    print(
        f"planner  {mode}, {samples} samples, k = {args.k}, seed {args.seed}, "
        f"knn {args.knn}, time limit {args.time_limit:g} s, {args.device}"
        + (f", margin {args.margin:g} m" if args.margin else "")
    )
    setup = warm_checker(problem)
    print(f"setup    checker (and world grid) ready in {setup:.2f} s, not in the times below")
    result, checked, wall = run_prm(
        problem,
        config,
        progress=not args.no_progress,
        desc=f"{mode} on {problem.name}",
        margin=args.margin,
    )
    success = result.success.reshape(-1)
    paths = result.paths()
    valid = [problem.path_is_valid(p) if ok else False for p, ok in zip(paths, success.tolist())]
    _print_result(problem, result, paths, valid, checked, wall, mode)
    out = None
    if not args.no_plot:
        out = Path(args.out or f"{_safe_name(problem.name)}_path.png")
        shown = [p for p, ok in zip(paths, success.tolist()) if ok]
        solved = int(success.sum())
        title = (
            f"{problem.name}: {mode}, {samples} samples, k={args.k}: solved {solved}/"
            f"{success.numel()}"
        )
        tp.scenes.plot_path(problem, shown, out, title=title)
        print(f"\npicture  {out}")
    if args.json:
        _write_json(args, problem, config, result, paths, valid, checked, wall, out)
    invalid = sum(1 for ok, v in zip(success.tolist(), valid) if ok and not v)
    if invalid:
        print(f"{prog}: {invalid} returned paths failed the finer check", file=sys.stderr)
        return 1
    return 0 if bool(success.any()) else 3


def _print_result(problem, result, paths, valid, checked, wall, mode) -> None:
    """The summary line, one line per query (up to 10), the phase table and a 6-DOF path."""
    success = result.success.reshape(-1)
    solved = int(success.sum())
    print(
        f"result   solved {solved}/{success.numel()} in {wall:.3f} s; "
        f"{result.info.get('milestones', 0)} milestones, {result.info.get('edges', 0)} edges, "
        f"{checked} states checked"
    )
    costs = result.cost.reshape(-1)
    for i, (ok, msg) in enumerate(zip(success.tolist(), result.messages)):
        if i >= 10:
            print(f"         ... {success.numel() - 10} more queries")
            break
        if ok:
            note = ""
            if not valid[i]:
                clear = problem.path_clearance(paths[i])
                note = "" if clear is None else f" (clearance {1e3 * clear:.2f} mm)"
            print(
                f"  query {i}: {paths[i].shape[0]} waypoints, cost {float(costs[i]):.4g}, "
                f"valid at a finer resolution: {'yes' if valid[i] else 'NO'}{note}"
            )
        else:
            print(f"  query {i}: {msg}")
    print()
    print(phase_table({mode: result.timings}))
    if solved and problem.dof == 6 and problem.num_queries == 1:
        print("\npath (x, y, z, yaw, pitch, roll):")
        for q in paths[0].tolist():
            print("  " + "  ".join(f"{v:8.3f}" for v in q))


def _write_json(args, problem, config, result, paths, valid, checked, wall, out) -> None:
    from torchplan._report import write_json

    write_json(
        args.json,
        {
            "problem": problem.name,
            "config": config.to_dict(),
            "margin": args.margin,
            "success": result.success.reshape(-1).tolist(),
            "valid": valid,
            "status": result.messages,
            "cost": [float(c) for c in result.cost.reshape(-1)],
            "timings": result.timings,
            "info": result.info,
            "states_checked": checked,
            "wall_s": wall,
            "paths": [p.tolist() for p in paths],
            "picture": str(out) if out else None,
        },
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
