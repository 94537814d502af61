"""``torchplan bench prm``: the PRM on MotionBenchMaker and on the paper's two problems.

Sections (each prints a table; everything goes to one JSON file):

- **mbm**: the shared MotionBenchMaker Panda problems (``$TORCHPLAN_SHARED/data/mbm/panda``):
  success, median and p95 seconds per problem for torchplan's lazy PRM, beside OMPL's PRM
  (its Python bindings) on the same problems with torchplan's checker as state validity checker
  and motion validator, under the same time limit; and the published anchors as text.
- **table1**: the paper's Table I, the piano (50,000 samples) and the helicopter (10,000),
  k = 15, lazy and non-lazy: the time split and success over seeds; OMPL's PRM on the same
  scene and checker grown to the same number of milestones.
- **scaling**: roadmap build time for 10k, 50k and 200k milestones of the piano.
- **meshes** (not in the default set): mesh worlds at real scale against FCL, and the mesh
  piano mover's problem from an OMPL.app ``.cfg`` (see :mod:`torchplan.bench.meshes`).

Every returned path (torchplan's and OMPL's) is checked again by ``Problem.path_is_valid``
(densified at a quarter of the planner's resolution, then ``checker.is_motion_valid`` between
dense states) and the count of valid paths is reported, beside the count of paths whose every
segment an independent ``MotionCertifier`` proves collision-free at every point ("certified";
torchplan's PRM certifies its motions itself with ``PRMConfig.certify``, ``--certify off`` turns
that off for comparison). With ``--device all`` the sections run on CUDA too when available.

Timing: a problem's time is the wall time of building the PRM and planning (the checker, with
its world grid, is built before and timed as ``setup``); OMPL's is its ``solve`` call.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import torch

from torchplan._report import format_table, machine_info, progress, write_json
from torchplan.bench._ompl import OMPLPlanner, ompl_available

__all__ = ["OMPLPlanner", "main", "mbm_one", "ompl_available", "path_certified", "table1_run"]

ANCHORS = (
    "published anchors (other machines, all 700 problems of the 7 scenarios): VAMP solves "
    "699/700 with RRT-Connect at a median 35 us on one desktop CPU core; cuRobo reports 100% "
    "on its MotionBenchMaker set at a median of about 31 ms on an RTX GPU. The paper's Table I "
    "(GTX 285): LSH GPU PRM lazy 371 ms (piano, 50k samples) and 278 ms (helicopter, 10k); "
    "non-lazy 771 ms and 756 ms."
)


def _quantile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    values = sorted(values)
    pos = q * (len(values) - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    return values[lo] + (values[hi] - values[lo]) * (pos - lo)


def _ms(seconds: float | None) -> float | int | None:
    """Milliseconds for a table cell: whole numbers from 100 ms up, one decimal below."""
    if seconds is None:
        return None
    ms = 1e3 * seconds
    return round(ms) if ms >= 100 else round(ms, 1)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _warm_checker(problem) -> float:
    """The checker and its world grid built before timing (see ``torchplan.cli.plan``)."""
    from torchplan.cli.plan import warm_checker

    return warm_checker(problem)


# --- OMPL ------------------------------------------------------------------------------------


def path_certified(problem, path: torch.Tensor) -> bool | None:
    """Whether every segment of ``path`` (L, dof) is certified collision-free in the problem's
    space by a fresh ``MotionCertifier`` of its checker (None when none can be built)."""
    from torchplan.planners.certify import MotionCertifier

    if problem.robot is None or path.shape[0] == 0:
        return None
    space = problem.config_space()
    # a finer tolerance than the planner's: pieces of certified motions may pass within 1 mm
    certifier = MotionCertifier.for_checker(problem.checker(), space, tolerance=1e-4)
    if certifier is None:
        return None
    path = path.to(device=space.device, dtype=space.dtype)
    valid, _ = certifier(path[:-1], path[1:])
    return bool(valid.all())


def _plan(problem, config):
    """(PlanResult, wall seconds) of a fresh PRM on the problem's queries."""
    from torchplan.planners import PRM

    device = problem.device
    _sync(device)
    t0 = time.perf_counter()
    prm = PRM(problem.validity_fn(), config, space=problem.config_space())
    result = prm.plan(problem.start, problem.goal)
    _sync(device)
    return result, time.perf_counter() - t0


def mbm_one(
    entry, config, device: str = "cpu", ompl_limit: float | None = None, robot=None
) -> dict:
    """One MotionBenchMaker problem: setup, torchplan's plan (and OMPL's when asked).

    ``robot``: the robot to plan for (default: the built-in Panda)."""
    t0 = time.perf_counter()
    problem = entry.load(device=device, robot=robot)
    load = time.perf_counter() - t0
    setup = _warm_checker(problem)
    ends = torch.stack([problem.start, problem.goal])
    ends_ok = problem.is_valid(ends).tolist()
    row = {
        "problem": entry.name,
        "scenario": entry.scenario,
        "load_s": load,
        "setup_s": setup,
        "start_valid": ends_ok[0],
        "goal_valid": ends_ok[1],
    }
    if not all(ends_ok):
        row.update(valid_problem=False)
        return row
    result, wall = _plan(problem, config)
    ok = bool(result.success)
    path = result.paths()[0]
    row.update(
        valid_problem=True,
        success=ok,
        time_s=wall,
        status=result.messages[0],
        path_valid=problem.path_is_valid(path) if ok else None,
        path_certified=path_certified(problem, path) if ok else None,
        planner_certified=bool(result.info.get("certified", False)),
        clearance_m=problem.path_clearance(path) if ok else None,
        waypoints=int(path.shape[0]) if ok else 0,
        milestones=int(result.info.get("milestones", 0)),
        timings=result.timings,
    )
    if ompl_limit is not None:
        planner = OMPLPlanner(problem, k=config.k, seed=config.seed)
        out = planner.solve(problem.start.cpu(), problem.goal.cpu(), ompl_limit)
        row.update(
            ompl_success=out["success"],
            ompl_time_s=out["time_s"],
            ompl_milestones=out["milestones"],
            ompl_path_valid=problem.path_is_valid(out["path"]) if out["success"] else None,
            ompl_path_certified=path_certified(problem, out["path"]) if out["success"] else None,
            ompl_clearance_m=problem.path_clearance(out["path"]) if out["success"] else None,
            ompl_state_checks=planner.state_checks,
            ompl_motion_checks=planner.motion_checks,
        )
    return row


def _mbm_summary(rows: list[dict], who: str) -> dict:
    key = "" if who == "torchplan" else "ompl_"
    valid = [r for r in rows if r.get("valid_problem")]
    ran = [r for r in valid if f"{key}success" in r]
    solved = [r for r in ran if r[f"{key}success"]]
    times = [r[f"{key}time_s"] for r in ran]
    solved_times = [r[f"{key}time_s"] for r in solved]
    paths_ok = sum(1 for r in solved if r.get(f"{key}path_valid"))
    paths_certified = sum(1 for r in solved if r.get(f"{key}path_certified"))
    clearances = [r[f"{key}clearance_m"] for r in solved if r.get(f"{key}clearance_m") is not None]
    worst = min(clearances) if clearances else None
    return {
        "planner": who,
        "problems": len(rows),
        "valid": len(valid),
        "run": len(ran),
        "solved": len(solved),
        "success %": round(100.0 * len(solved) / max(len(ran), 1), 2),
        "median ms": _ms(_quantile(times, 0.5)),
        "p95 ms": _ms(_quantile(times, 0.95)),
        "median solved ms": _ms(_quantile(solved_times, 0.5)),
        "paths valid": f"{paths_ok}/{len(solved)}",
        "certified": f"{paths_certified}/{len(solved)}",
        "worst clearance mm": None if worst is None else round(1e3 * worst, 2),
    }


def run_mbm(args, device: str, log) -> dict:
    from torchplan.planners import PRMConfig
    from torchplan.scenes import mbm_problems

    entries = mbm_problems(args.mbm_root)
    if args.mbm_per_scenario:
        by_scenario: dict[str, list] = {}
        for e in entries:
            by_scenario.setdefault(e.scenario, []).append(e)
        entries = [e for es in by_scenario.values() for e in es[: args.mbm_per_scenario]]
    config = PRMConfig(seed=args.seed, time_limit=args.time_limit, certify=_certify(args))
    robot = _mbm_robot(args.robot, device)
    rows = []
    use_ompl = args.ompl and ompl_available() and device == "cpu"
    for i, entry in enumerate(
        progress(entries, desc=f"MotionBenchMaker {device}", enabled=not args.quiet)
    ):
        ompl_here = use_ompl and (args.ompl_every <= 1 or i % args.ompl_every == 0)
        limit = args.time_limit if ompl_here else None
        rows.append(mbm_one(entry, config, device, limit, robot=robot))
    summary = [_mbm_summary(rows, "torchplan")]
    if use_ompl:
        summary.append(_mbm_summary(rows, "OMPL PRM"))
    by_scenario = []
    for scenario in sorted({r["scenario"] for r in rows}):
        part = [r for r in rows if r["scenario"] == scenario]
        s = _mbm_summary(part, "torchplan")
        s = {"scenario": scenario, **{k: v for k, v in s.items() if k != "planner"}}
        if use_ompl:
            o = _mbm_summary(part, "OMPL PRM")
            s["ompl solved"] = f"{o['solved']}/{o['run']}"
            s["ompl median ms"] = o["median ms"]
        by_scenario.append(s)
    invalid = [r["problem"] for r in rows if not r.get("valid_problem")]
    setups = [r["setup_s"] for r in rows]
    log(
        f"\nMotionBenchMaker ({device}, {args.robot} Panda): {len(rows)} problems, time limit "
        f"{args.time_limit:g} s "
        f"per problem and planner; torchplan lazy PRM (defaults: {config.num_samples} samples, "
        f"k = {config.k}, certify {config.certify!r}); "
        f"paths valid = every dense state and motion at a quarter of the planner's resolution; "
        f"certified = every segment proven free by an independent MotionCertifier; checker "
        f"setup median {_ms(_quantile(setups, 0.5))} ms (not included)"
    )
    log(format_table(summary))
    log("")
    log(format_table(by_scenario))
    if invalid:
        log(
            f"{len(invalid)} problems have a start or goal in collision with the built-in Panda's "
            f"spheres ({args.robot}) and are left out: {', '.join(invalid[:12])}"
            + (" ..." if len(invalid) > 12 else "")
        )
    if use_ompl and args.ompl_every > 1:
        log(f"OMPL ran on every {args.ompl_every}th problem ({summary[1]['run']} problems).")
    log(ANCHORS)
    return {
        "summary": summary,
        "by_scenario": by_scenario,
        "rows": rows,
        "invalid": invalid,
        "time_limit_s": args.time_limit,
        "anchors": ANCHORS,
    }


def _mbm_robot(which: str, device: str):
    """The Panda to plan MotionBenchMaker problems for: the built-in one, or the published
    59-sphere model of the shared ``panda_spherized.urdf`` (the model VAMP's numbers use)."""
    from torchplan.robot import Robot

    if which == "builtin":
        return Robot.builtin("panda").to(device=device)
    from torchplan._paths import shared_dir
    from torchplan.scenes import ProblemError

    shared = shared_dir()
    folder = None if shared is None else shared / "data" / "robots" / "panda"
    if folder is None or not (folder / "panda_spherized.urdf").is_file():
        raise ProblemError(
            "--robot spherized: data/robots/panda/panda_spherized.urdf not found; set "
            "TORCHPLAN_SHARED to the folder holding data/"
        )
    urdf = folder / "panda_spherized.urdf"
    robot = Robot.from_urdf(urdf, spheres=urdf, srdf=folder / "panda.srdf")
    return robot.to(device=device)


# --- Table I -----------------------------------------------------------------------------------


def _certify(args) -> bool | str:
    return {"auto": "auto", "off": False, "on": True}[getattr(args, "certify", "auto")]


def table1_run(
    problem,
    samples: int,
    k: int,
    lazy: bool,
    seed: int,
    time_limit: float,
    certify: bool | str = "auto",
) -> dict:
    """One PRM run with a fixed sample count (the paper's setting): timings, success, validity."""
    from torchplan.planners import PRMConfig

    config = PRMConfig(
        num_samples=samples,
        max_samples=samples,
        k=k,
        lazy=lazy,
        seed=seed,
        time_limit=time_limit,
        certify=certify,
    )
    result, wall = _plan(problem, config)
    ok = bool(result.success)
    path = result.paths()[0]
    return {
        "success": ok,
        "wall_s": wall,
        "timings": result.timings,
        "milestones": int(result.info.get("milestones", 0)),
        "edges": int(result.info.get("edges", 0)),
        "path_valid": problem.path_is_valid(path) if ok else None,
        "path_certified": path_certified(problem, path) if ok else None,
        "status": result.messages[0],
    }


def run_table1(args, device: str, log) -> dict:
    from torchplan.cli.plan import PHASES
    from torchplan.scenes import helicopter, piano

    specs = [("piano", piano, args.piano_samples), ("helicopter", helicopter, args.heli_samples)]
    rows, runs = [], {}
    for name, make, samples in specs:
        problem = make(device=device)
        setup = _warm_checker(problem)
        for lazy in (True, False):
            mode = "lazy" if lazy else "non-lazy"
            out = []
            for seed in progress(
                range(args.seeds), desc=f"{name} {mode} {device}", enabled=not args.quiet
            ):
                out.append(
                    table1_run(
                        problem, samples, args.k, lazy, seed, args.table1_limit, _certify(args)
                    )
                )
            runs[f"{name}/{mode}"] = out
            row = {
                "problem": name,
                "samples": samples,
                "mode": mode,
                "solved": f"{sum(r['success'] for r in out)}/{len(out)}",
            }
            for key in (*PHASES, "total"):
                label = key.replace("local_planning", "local plan") + " ms"
                row[label] = _ms(statistics.median(r["timings"][key] for r in out))
            row["milestones"] = int(statistics.median(r["milestones"] for r in out))
            good = sum(1 for r in out if r["path_valid"])
            row["paths valid"] = f"{good}/{sum(r['success'] for r in out)}"
            proven = sum(1 for r in out if r["path_certified"])
            row["certified"] = f"{proven}/{sum(r['success'] for r in out)}"
            row["setup ms"] = _ms(setup)
            rows.append(row)
    log(
        f"\nTable I ({device}): k = {args.k}, median over {args.seeds} seeds, fixed sample "
        f"counts; time limit {args.table1_limit:g} s; setup = checker and world grid, not included"
    )
    log(format_table(rows))
    ompl_rows = []
    if args.ompl and ompl_available() and device == "cpu":
        for name, make, _ in specs:
            problem = make()
            lazy_runs = runs[f"{name}/lazy"]
            target = int(statistics.median(r["milestones"] for r in lazy_runs))
            out = []
            for seed in range(args.ompl_seeds):
                planner = OMPLPlanner(problem, k=args.k, seed=seed)
                res = planner.solve_with_milestones(
                    problem.start, problem.goal, target, args.ompl_table1_limit
                )
                res["path_valid"] = problem.path_is_valid(res["path"]) if res["success"] else None
                res["state_checks"], res["motion_checks"] = (
                    planner.state_checks,
                    planner.motion_checks,
                )
                res.pop("path")
                out.append(res)
            runs[f"{name}/ompl"] = out
            ompl_rows.append(
                {
                    "problem": name,
                    "target milestones": target,
                    "milestones": int(statistics.median(r["milestones"] for r in out)),
                    "solved": f"{sum(r['success'] for r in out)}/{len(out)}",
                    "build ms": _ms(statistics.median(r["build_s"] for r in out)),
                    "query ms": _ms(statistics.median(r["query_s"] for r in out)),
                    "total ms": _ms(statistics.median(r["time_s"] for r in out)),
                    "paths valid": f"{sum(1 for r in out if r['path_valid'])}/"
                    f"{sum(r['success'] for r in out)}",
                }
            )
        log(
            f"\nOMPL PRM on the same scenes and checker, grown to the lazy runs' median milestone "
            f"count, k = {args.k}, {args.ompl_seeds} seeds, "
            f"time limit {args.ompl_table1_limit:g} s:"
        )
        log(format_table(ompl_rows))
    return {"rows": rows, "ompl": ompl_rows, "runs": runs}


# --- scaling -----------------------------------------------------------------------------------


def run_scaling(args, device: str, log) -> dict:
    from torchplan.planners import PRM, PRMConfig
    from torchplan.scenes import piano

    problem = piano(device=device)
    _warm_checker(problem)
    space = problem.config_space()
    pilot = space.sample(torch.arange(20_000, device=space.device), seed=31)
    free = float(problem.is_valid(pilot).float().mean())
    rows = []
    for target in args.scaling:
        samples = math.ceil(target / max(free, 1e-3))
        for lazy in (True, False) if target <= args.scaling_checked_max else (True,):
            prm = PRM(
                problem.validity_fn(),
                PRMConfig(num_samples=samples, k=args.k, lazy=lazy, seed=args.seed),
                space=space,
            )
            _sync(space.device)
            t0 = time.perf_counter()
            timings = prm.build(samples)
            _sync(space.device)
            wall = time.perf_counter() - t0
            n = prm.num_milestones
            rows.append(
                {
                    "milestones": n,
                    "samples": samples,
                    "edges checked": "all" if not lazy else "none",
                    "sampling ms": _ms(timings["sampling"]),
                    "collision ms": _ms(timings["collision"]),
                    "knn ms": _ms(timings["knn"]),
                    "graph ms": _ms(timings["graph"]),
                    "local plan ms": _ms(timings["local_planning"]),
                    "total ms": _ms(wall),
                    "us per milestone": round(1e6 * wall / max(n, 1), 1),
                }
            )
            del prm
    log(
        f"\nScaling ({device}): piano roadmap builds (free fraction {free:.3f}, k = {args.k}); "
        "linear = constant us per milestone"
    )
    log(format_table(rows))
    return {"rows": rows, "free_fraction": free}


# --- main ----------------------------------------------------------------------------------------


def _parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run under ~2 minutes: 1 problem per scenario, 1 seed, small scaling",
    )
    p.add_argument(
        "--sections",
        default="mbm,table1,scaling",
        help="comma-separated: mbm, table1, scaling, meshes (default mbm,table1,scaling)",
    )
    p.add_argument("--device", default="all", help="cpu, cuda, or all available (default)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--time-limit",
        type=float,
        default=None,
        help="seconds per MotionBenchMaker problem and planner (PRMConfig's default, 30; quick 3)",
    )
    p.add_argument("--mbm-root", default=None, help="folder of the scenarios (default: shared)")
    p.add_argument(
        "--mbm-per-scenario",
        type=int,
        default=None,
        help="first N problems of each scenario (default all; quick 1)",
    )
    p.add_argument(
        "--robot",
        choices=("builtin", "spherized"),
        default="builtin",
        help="MotionBenchMaker robot: the built-in Panda (conservative fitted spheres) or the "
        "shared published sphere model, panda_spherized.urdf (default builtin)",
    )
    p.add_argument(
        "--certify",
        choices=("auto", "on", "off"),
        default="auto",
        help="PRMConfig.certify for torchplan's PRM: prove motions free (auto/on) or check them "
        "at the resolution only (off); default auto",
    )
    p.add_argument("--no-ompl", dest="ompl", action="store_false", help="skip OMPL")
    p.add_argument(
        "--ompl-every",
        type=int,
        default=1,
        help="run OMPL on every Nth MotionBenchMaker problem (default 1 = all)",
    )
    p.add_argument("--seeds", type=int, default=None, help="Table I seeds (20; quick 1)")
    p.add_argument("--ompl-seeds", type=int, default=None, help="OMPL Table I seeds (3; quick 1)")
    p.add_argument("--k", type=int, default=15)
    p.add_argument("--piano-samples", type=int, default=50_000)
    p.add_argument("--heli-samples", type=int, default=10_000)
    p.add_argument(
        "--table1-limit", type=float, default=None, help="seconds per Table I run (300; quick 60)"
    )
    p.add_argument(
        "--ompl-table1-limit",
        type=float,
        default=None,
        help="seconds per OMPL Table I run (120; quick 5)",
    )
    p.add_argument(
        "--scaling",
        default=None,
        help="milestone counts (default 10000,50000,200000; quick 10000,50000)",
    )
    p.add_argument(
        "--scaling-checked-max",
        type=int,
        default=None,
        help="also time non-lazy builds (all edges checked) up to this size (50000; quick 10000)",
    )
    p.add_argument(
        "--mesh-sizes",
        default=None,
        help="meshes: scene triangle counts (default 10000,50000,100000; quick 10000)",
    )
    p.add_argument("--mesh-resolution", type=float, default=0.02, help="meshes: grid spacing m")
    p.add_argument("--mesh-batch", type=int, default=100_000, help="meshes: configs per call")
    p.add_argument("--mesh-reps", type=int, default=5, help="meshes: timed calls (median)")
    p.add_argument("--mesh-fcl", type=int, default=10_000, help="meshes: configs checked by FCL")
    p.add_argument("--omplapp", default=None, help="meshes: an OMPL.app resources/3D folder")
    p.add_argument("--omplapp-scale", type=float, default=0.0254, help="metres per unit")
    p.add_argument("--out", default=None, help="JSON path (default bench_out/prm[_quick].json)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def main(argv: list[str] | None = None, prog: str = "torchplan bench prm") -> int:
    from torchplan.planners import PRMConfig

    args = _parser(prog).parse_args(argv)
    q = args.quick
    args.time_limit = args.time_limit or (3.0 if q else PRMConfig().time_limit)
    args.mbm_per_scenario = args.mbm_per_scenario or (1 if q else None)
    args.seeds = args.seeds or (1 if q else 20)
    args.ompl_seeds = args.ompl_seeds or (1 if q else 3)
    args.table1_limit = args.table1_limit or (60.0 if q else 300.0)
    args.ompl_table1_limit = args.ompl_table1_limit or (5.0 if q else 120.0)
    if args.scaling_checked_max is None:
        args.scaling_checked_max = 10_000 if q else 50_000
    scaling = args.scaling or ("10000,50000" if q else "10000,50000,200000")
    try:
        args.scaling = [int(v) for v in scaling.split(",") if v.strip()]
    except ValueError:
        print(f"{prog}: --scaling: expected comma-separated ints, got {scaling!r}", file=sys.stderr)
        return 2
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = [s for s in sections if s not in ("mbm", "table1", "scaling", "meshes")]
    if unknown:
        print(
            f"{prog}: --sections: unknown {unknown}; expected mbm, table1, scaling, meshes",
            file=sys.stderr,
        )
        return 2
    sizes = args.mesh_sizes or ("10000" if q else "10000,50000,100000")
    try:
        args.mesh_sizes = [int(v) for v in sizes.split(",") if v.strip()]
    except ValueError:
        print(f"{prog}: --mesh-sizes: expected ints, got {sizes!r}", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.device == "all":
        devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    elif args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"{prog}: --device {args.device}: CUDA is not available here", file=sys.stderr)
        return 2
    else:
        devices = [args.device]

    from torchplan.scenes import ProblemError

    def log(text: str = "") -> None:
        print(text, flush=True)

    results: dict = {
        "machine": machine_info(devices[-1]),
        "argv": list(argv or []),
        "quick": q,
        "sections": {},
    }
    log(
        f"torchplan bench prm{' --quick' if q else ''}: {results['machine']['processor']}, "
        f"{results['machine']['cpu_count']} CPUs, {torch.get_num_threads()} torch threads, "
        f"torch {torch.__version__}, devices {devices}"
        + ("" if ompl_available() or not args.ompl else "; OMPL not installed, skipped")
    )
    t_start = time.perf_counter()
    for device in devices:
        for section in sections:
            t0 = time.perf_counter()
            try:
                if section == "mbm":
                    out = run_mbm(args, device, log)
                elif section == "table1":
                    out = run_table1(args, device, log)
                elif section == "meshes":
                    from torchplan.bench.meshes import run_meshes

                    out = run_meshes(args, device, log)
                else:
                    out = run_scaling(args, device, log)
            except ProblemError as exc:
                log(f"\n{section} ({device}): skipped: {exc}")
                out = {"skipped": str(exc)}
            out["section_s"] = time.perf_counter() - t0
            results["sections"][f"{section}/{device}"] = out
    results["total_s"] = time.perf_counter() - t_start
    out_path = Path(args.out or ("bench_out/prm_quick.json" if q else "bench_out/prm.json"))
    write_json(out_path, _jsonable(results))
    log(f"\ntotal {results['total_s']:.1f} s; results in {out_path}")
    return 0


def _jsonable(value):
    """Tensors and paths to plain values for JSON."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, torch.Tensor):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return value


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
