"""``torchplan bench collision``: sphere collision fidelity against FCL, problems, throughput.

Three parts, each printed as a table and written to one JSON file:

* **fidelity**: random Panda configurations in the 7 MotionBenchMaker scenarios (spread over
  each scenario's 50 scenes), checked with spheres (``CollisionChecker``) and with the exact
  collision meshes (FCL through python-fcl: link meshes as BVH models, boxes and cylinders as
  exact FCL primitives; self-collision between the link pairs the robot tests, i.e. all pairs but
  the SRDF's disabled ones). A *miss* is a configuration the spheres call valid whose meshes
  collide. Misses *beyond the tolerance* ``tol`` (the sphere fitter's certified 1 mm): for the
  world, the meshes still collide with every obstacle shrunk by ``tol`` on each face (they
  penetrate deeper than ``tol``); for self-collision, the sphere self-clearance exceeds ``2 tol``
  (two surfaces that cross meet at a point each model covers within ``tol``). The
  *false-collision rate* is the share of mesh-free configurations the spheres call in collision.
* **problems**: the 350 shared problems' start and goal states checked with the published
  spheres, the auto spheres and the built-in Panda (``tp.Robot.builtin("panda")``).
* **narrow** (``--parts narrow``): the built-in Panda's spheres alone, with the exact mesh
  narrow phase behind them, and FCL: misses, false-collision rate, throughput (``_narrow``).
* **throughput**, float32: ``is_valid`` on a batch of configurations per scenario (FK, spheres,
  world, self-collision), pytorch-kinematics FK alone and torchplan's sphere posing alone beside
  it, and ``is_motion_valid`` / ``check_motion`` on random 1-rad edges; on CUDA too when present.

Needs the shared data (``$TORCHPLAN_SHARED``) and python-fcl (the ``bench`` extra).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchplan._report import (
    format_table,
    machine_info,
    progress,
    sync,
    time_call,
    write_json,
)
from torchplan.collision.oracle import MeshOracle

__all__ = ["main", "panda_robots", "problem_states", "random_edges"]

SCENARIOS = (
    "bookshelf_small",
    "bookshelf_tall",
    "bookshelf_thin",
    "box",
    "cage",
    "table_pick",
    "table_under_pick",
)
TOLERANCE = 0.001  # m: the auto sphere fitter's certified surface tolerance


def panda_robots(shared: Path, models=("published", "auto")) -> dict[str, Any]:
    """The shared MotionBenchMaker Panda with the published 59 spheres and/or fitted ones
    (``"auto"``), and/or the built-in Panda (``"builtin"``: the same kinematics and links, its
    packaged spheres, self-collision pairs by its own rule instead of the SRDF)."""
    import torchplan as tp

    root = shared / "data/robots/panda"
    spheres = {"published": str(root / "panda_spherized.urdf"), "auto": "auto"}
    return {
        m: tp.Robot.builtin("panda")
        if m == "builtin"
        else tp.Robot.from_urdf(root / "panda.urdf", spheres=spheres[m], srdf=root / "panda.srdf")
        for m in models
    }


def problem_states(shared: Path, scenario: str, index: int, joint_names) -> tuple:
    """(scene path, start (dof,), goal (dof,)) of one shared problem, float64 tensors."""
    from torchplan.world import read_motion_plan_request

    folder = shared / f"data/mbm/panda/{scenario}_panda"
    req = read_motion_plan_request(folder / f"request{index:04d}.yaml")
    start = torch.tensor(req.start_for(joint_names), dtype=torch.float64)
    goal = torch.tensor(req.goal_for(joint_names), dtype=torch.float64)
    return folder / f"scene{index:04d}.yaml", start, goal


def random_edges(robot, num: int, length: float, generator: torch.Generator):
    """``num`` edges from uniform configurations in random directions, ``length`` rad long."""
    q0 = robot.sample(num, generator=generator)
    d = torch.randn(q0.shape, generator=generator, dtype=q0.dtype, device=q0.device)
    q1 = q0 + length * d / d.norm(dim=1, keepdim=True)
    return q0, q1


def fidelity(robots, shared: Path, configs: int, seed: int, show: bool) -> list[dict]:
    """Per scenario and sphere model: misses, misses beyond tolerance, false-collision rate."""
    import torchplan as tp

    oracle = MeshOracle(next(iter(robots.values())))
    robots = {m: r.to(dtype=torch.float64) for m, r in robots.items()}
    rows = []
    per_scene = max(1, math.ceil(configs / 50))
    for scenario in SCENARIOS:
        folder = shared / f"data/mbm/panda/{scenario}_panda"
        stats = {
            m: dict.fromkeys(("valid", "miss", "miss_tol", "false", "mesh_free"), 0) for m in robots
        }
        total, mesh_hits, self_hits = 0, 0, 0
        scenes = range(1, 51)
        for index in progress(scenes, desc=f"fidelity {scenario}", enabled=show):
            if total >= configs:
                break
            world = tp.World.from_moveit_scene(
                folder / f"scene{index:04d}.yaml", dtype=torch.float64
            )
            count = min(per_scene, configs - total)
            g = torch.Generator().manual_seed(seed * 1000 + index)
            q = oracle.robot.sample(count, generator=g)
            oracle.set_world(world.cuboids.numpy(), world.cylinders.numpy())
            world_hit, self_hit = oracle.check(q)
            hit = world_hit | self_hit
            shrunk_world = np.zeros_like(world_hit)
            self_clear = {}
            verdict = {}
            for model, r in robots.items():
                verdict[model] = tp.CollisionChecker(r, world).is_valid(q).numpy()
                self_only = tp.CollisionChecker(r, tp.World(dtype=torch.float64))
                self_clear[model] = self_only.distance(q).numpy()
            # only configurations some model calls valid but whose meshes hit need the shrunk world
            suspects = np.flatnonzero(world_hit & np.any([v for v in verdict.values()], 0))
            if suspects.size:
                oracle.set_world(world.cuboids.numpy(), world.cylinders.numpy(), TOLERANCE)
                shrunk, _ = oracle.check(q[suspects], self_collision=False)
                shrunk_world[suspects] = shrunk
            for model in robots:
                v, s = verdict[model], stats[model]
                deep = shrunk_world | (self_hit & (self_clear[model] > 2 * TOLERANCE))
                s["valid"] += int(v.sum())
                s["miss"] += int((v & hit).sum())
                s["miss_tol"] += int((v & deep).sum())
                s["false"] += int((~v & ~hit).sum())
                s["mesh_free"] += int((~hit).sum())
            total += count
            mesh_hits += int(hit.sum())
            self_hits += int(self_hit.sum())
        for model, s in stats.items():
            rows.append(
                {
                    "scenario": scenario,
                    "spheres": model,
                    "configs": total,
                    "mesh_collide": mesh_hits,
                    "mesh_self": self_hits,
                    "sphere_valid": s["valid"],
                    "missed": s["miss"],
                    "missed_beyond_tol": s["miss_tol"],
                    "false_collision_rate": s["false"] / max(s["mesh_free"], 1),
                }
            )
    return rows


def problems(robots, shared: Path, show: bool) -> list[dict]:
    """Start and goal validity of the 350 shared problems, per sphere model."""
    import torchplan as tp

    rows = []
    for model, robot in robots.items():
        r = robot.to(dtype=torch.float64)
        both, bad = 0, []
        for scenario in progress(SCENARIOS, desc=f"problems {model}", enabled=show):
            for index in range(1, 51):
                scene, start, goal = problem_states(shared, scenario, index, r.joint_names)
                checker = tp.CollisionChecker(
                    r, tp.World.from_moveit_scene(scene, dtype=torch.float64)
                )
                ok = checker.is_valid(torch.stack([start, goal]))
                if bool(ok.all()):
                    both += 1
                else:
                    which = "+".join(n for n, v in zip(("start", "goal"), ok.tolist()) if not v)
                    bad.append(f"{scenario}/{index:04d} ({which})")
        rows.append(
            {"spheres": model, "problems": 350, "start_and_goal_valid": both, "invalid": bad}
        )
    return rows


def _timed(fn, repeat: int, device: str, warmup: int = 1):
    """``time_call`` plus ``cpu``: process CPU seconds per call (all threads together), which
    other processes on a shared machine disturb less than wall time."""
    for _ in range(warmup):
        fn()
    sync(device)
    start = time.process_time()
    timing, out = time_call(fn, repeat=repeat, device=device)
    timing["cpu"] = (time.process_time() - start) / repeat
    return timing, out


def throughput(
    robot, shared: Path, device: str, configs: int, edges: int, resolution: float, repeat: int
) -> list[dict]:
    """float32 timings on ``device``: FK, spheres, is_valid per scenario, motion checks."""
    import torchplan as tp

    r = robot.to(device=device, dtype=torch.float32)
    g = torch.Generator(device=device).manual_seed(0)
    q = r.sample(configs, generator=g)
    rows = []
    t_fk, _ = _timed(lambda: r.forward_kinematics(q), repeat, device)
    t_sp, _ = _timed(lambda: r.spheres(q), repeat, device)
    rows.append(
        {
            "device": device,
            "what": "pytorch-kinematics FK (all links)",
            "scene": "-",
            "batch": configs,
            "median_s": t_fk.median,
            "cpu_s": t_fk["cpu"],
            "per_s": configs / t_fk.median,
        }
    )
    rows.append(
        {
            "device": device,
            "what": "torchplan FK + spheres",
            "scene": "-",
            "batch": configs,
            "median_s": t_sp.median,
            "cpu_s": t_sp["cpu"],
            "per_s": configs / t_sp.median,
        }
    )
    checkers = {}
    for scenario in SCENARIOS:
        scene = shared / f"data/mbm/panda/{scenario}_panda/scene0001.yaml"
        world = tp.World.from_moveit_scene(scene, device=device)
        start = time.perf_counter()
        checker = checkers[scenario] = tp.CollisionChecker(r, world)
        checker.is_valid(q)  # the first large batch also builds the world grid
        sync(device)
        first = time.perf_counter() - start
        t, valid = _timed(lambda c=checker: c.is_valid(q), repeat, device, warmup=0)
        rows.append(
            {
                "device": device,
                "what": "is_valid",
                "scene": scenario,
                "batch": configs,
                "median_s": t.median,
                "cpu_s": t["cpu"],
                "per_s": configs / t.median,
                "valid_fraction": float(valid.float().mean()),
                "first_call_s": first,
            }
        )
    checker = checkers["bookshelf_thin"]
    gen = torch.Generator(device=device).manual_seed(1)
    q0, q1 = random_edges(r, edges, 1.0, gen)
    for name, fn in (
        ("is_motion_valid", checker.is_motion_valid),
        ("check_motion", checker.check_motion),
    ):
        t, out = _timed(lambda f=fn: f(q0, q1, resolution), repeat, device)
        valid = out if isinstance(out, torch.Tensor) else out.valid
        rows.append(
            {
                "device": device,
                "what": f"{name} (1 rad edges, res {resolution})",
                "scene": "bookshelf_thin",
                "batch": edges,
                "median_s": t.median,
                "cpu_s": t["cpu"],
                "per_s": edges / t.median,
                "valid_fraction": float(valid.float().mean()),
            }
        )
    return rows


def main(argv: list[str] | None = None, prog: str = "torchplan bench collision") -> int:
    from torchplan._paths import shared_dir

    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    parser.add_argument("--configs", type=int, help="fidelity configurations per scenario (10000)")
    parser.add_argument("--batch", type=int, help="is_valid batch for throughput (100000)")
    parser.add_argument("--edges", type=int, help="edges for motion throughput (10000)")
    parser.add_argument("--resolution", type=float, default=0.05, help="edge resolution, rad")
    parser.add_argument(
        "--parts", default="fidelity,problems,throughput", help="comma-separated parts to run"
    )
    parser.add_argument("--device", default="all", help="cpu, cuda, or all available")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    parser.add_argument("--out", default="bench_out/collision.json", help="JSON output path")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    quick = args.quick
    configs = args.configs or (300 if quick else 10_000)
    batch = args.batch or (20_000 if quick else 100_000)
    edges = args.edges or (1_000 if quick else 10_000)
    repeat = 1 if quick else 3
    parts = {p.strip() for p in args.parts.split(",") if p.strip()}
    shared = shared_dir(required=True)
    show = not args.no_progress
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    if args.device != "all":
        devices = [args.device]
    models = ("published", "auto", "builtin")
    robots = panda_robots(shared, models)
    report: dict[str, Any] = {
        "machine": machine_info(devices[-1]),
        "settings": {
            "fidelity_configs_per_scenario": configs,
            "batch": batch,
            "edges": edges,
            "resolution": args.resolution,
            "tolerance_m": TOLERANCE,
            "seed": args.seed,
            "spheres": {m: robots[m].num_spheres for m in models},
            "self_pairs": {m: len(robots[m].self_collision_pairs) for m in models},
        },
    }
    print(
        f"{prog}: {torch.get_num_threads()} threads, devices {', '.join(devices)}; spheres "
        + ", ".join(f"{m} {robots[m].num_spheres}" for m in models)
    )
    if "fidelity" in parts:
        rows = fidelity(robots, shared, configs, args.seed, show)
        report["fidelity"] = rows
        print(f"\nFidelity against exact mesh collision (FCL), tolerance {TOLERANCE * 1000:g} mm:")
        print(format_table(rows))
        for model in models:
            mine = [r for r in rows if r["spheres"] == model]
            missed = sum(r["missed_beyond_tol"] for r in mine)
            total = sum(r["configs"] for r in mine)
            rate = np.mean([r["false_collision_rate"] for r in mine])
            print(
                f"  {model}: {missed} of {total} configurations missed beyond tolerance; "
                f"mean false-collision rate {rate:.3f}"
            )
    if "problems" in parts:
        rows = problems(robots, shared, show)
        report["problems"] = rows
        print("\nShared problems with a valid start and goal:")
        print(format_table([{k: v for k, v in r.items() if k != "invalid"} for r in rows]))
        for r in rows:
            if r["invalid"]:
                print(
                    f"  {r['spheres']}: invalid {', '.join(r['invalid'][:10])}"
                    + (" ..." if len(r["invalid"]) > 10 else "")
                )
    if "narrow" in parts:
        from torchplan.bench._narrow import narrow_rows, ratio, summary

        rows = narrow_rows(robots, shared, SCENARIOS, configs, args.seed)
        report["narrow"] = rows
        print("\nSpheres, spheres + exact mesh narrow phase, FCL (built-in Panda, float64, CPU):")
        print(format_table(rows))
        print("\n".join(summary(rows)))
        print(f"  spheres+exact throughput: {ratio(rows):.3f} x spheres only (CPU seconds)")
    if "throughput" in parts:
        rows = []
        for device in devices:
            rows += throughput(
                robots["published"], shared, device, batch, edges, args.resolution, repeat
            )
        report["throughput"] = rows
        print(
            f"\nThroughput, float32, published spheres ({robots['published'].num_spheres}), "
            f"{torch.get_num_threads()} threads:"
        )
        columns = ["device", "what", "scene", "batch", "median_s", "cpu_s", "per_s"]
        columns += ["valid_fraction"]
        print(format_table(rows, [*columns, "first_call_s"]))
        for device in devices:
            mine = [r for r in rows if r["device"] == device]
            fk = next(r["median_s"] for r in mine if r["what"].startswith("pytorch"))
            valid = float(np.median([r["median_s"] for r in mine if r["what"] == "is_valid"]))
            print(
                f"  {device}: is_valid takes {valid:.3g} s for {batch:,} configurations (median "
                f"over scenes, {batch / valid:,.0f}/s), {valid / fk:.2f} x pytorch-kinematics FK"
            )
    path = write_json(args.out, report)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
