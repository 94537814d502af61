"""The ``narrow`` part of ``torchplan bench collision``: spheres, spheres + exact meshes, FCL.

The built-in Panda (conservative spheres) with the shared Panda's collision meshes: random
configurations spread over each MotionBenchMaker scenario's scenes, decided by the spheres alone
(``exact="never"``), by the spheres with the mesh narrow phase behind them (``exact="always"``)
and by FCL (the reference). Per scenario and method: misses (called free, meshes collide),
false-collision rate (share of mesh-free configurations called colliding), and configurations
per second of process CPU time and of wall time (the same batches, methods interleaved).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import torch

from torchplan.collision.oracle import MeshOracle

__all__ = ["narrow_rows"]

METHODS = ("spheres", "spheres+exact", "fcl")


def _clock(fn):
    """(result, wall seconds, process CPU seconds) of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def narrow_rows(
    robots, shared: Path, scenarios, configs: int, seed: int, scenes: int = 5
) -> list[dict]:
    """One row per scenario and method (see the module docstring); ``configs`` per scenario
    over its first ``scenes`` scenes, float64 on the CPU. robots: ``{"builtin": the built-in
    Panda, "published": the shared Panda, whose collision meshes are used}``."""
    import torchplan as tp

    robot = robots["builtin"].to(dtype=torch.float64)
    meshes = robots["published"].collision_meshes
    oracle = MeshOracle(robot, meshes)
    rows = []
    per_scene = max(1, math.ceil(configs / scenes))
    for scenario in scenarios:
        folder = shared / f"data/mbm/panda/{scenario}_panda"
        stats = {m: dict.fromkeys(("valid", "miss", "false", "wall", "cpu"), 0.0) for m in METHODS}
        total = mesh_free = 0
        for index in range(1, scenes + 1):  # one scene per step: building each world
            count = min(per_scene, configs - total)
            if count <= 0:
                break
            world = tp.World.from_moveit_scene(
                folder / f"scene{index:04d}.yaml", dtype=torch.float64
            )
            q = robot.sample(count, generator=torch.Generator().manual_seed(seed * 1000 + index))
            spheres = tp.CollisionChecker(robot, world)
            exact = tp.CollisionChecker(robot, world, exact="always", collision_meshes=meshes)
            # warm at full size: the first large call builds the world's grid and the mesh model
            spheres.is_valid(q)
            exact.is_valid(q)
            oracle.set_world(world.cuboids.numpy(), world.cylinders.numpy())
            (hits, wall_f, cpu_f) = _clock(lambda q=q: oracle.check(q))
            hit = torch.as_tensor(hits[0] | hits[1])
            verdicts = {}
            for name, checker in (("spheres", spheres), ("spheres+exact", exact)):
                verdicts[name], wall, cpu = _clock(lambda c=checker, q=q: c.is_valid(q))
                stats[name]["wall"] += wall
                stats[name]["cpu"] += cpu
            verdicts["fcl"] = ~hit
            stats["fcl"]["wall"] += wall_f
            stats["fcl"]["cpu"] += cpu_f
            for name, valid in verdicts.items():
                s = stats[name]
                s["valid"] += int(valid.sum())
                s["miss"] += int((valid & hit).sum())
                s["false"] += int((~valid & ~hit).sum())
            total += count
            mesh_free += int((~hit).sum())
        for name, s in stats.items():
            rows.append(
                {
                    "scenario": scenario,
                    "method": name,
                    "configs": total,
                    "mesh_free": mesh_free,
                    "called_valid": int(s["valid"]),
                    "missed": int(s["miss"]),
                    "false_collision_rate": s["false"] / max(mesh_free, 1),
                    "per_cpu_s": total / max(s["cpu"], 1e-12),
                    "per_wall_s": total / max(s["wall"], 1e-12),
                }
            )
    return rows


def summary(rows: list[dict]) -> list[str]:
    """One line per method: misses, pooled false-collision rate, throughput over all rows."""
    lines = []
    for name in METHODS:
        mine = [r for r in rows if r["method"] == name]
        if not mine:
            continue
        configs = sum(r["configs"] for r in mine)
        free = sum(r["mesh_free"] for r in mine)
        false = sum(r["false_collision_rate"] * r["mesh_free"] for r in mine)
        cpu = sum(r["configs"] / r["per_cpu_s"] for r in mine)
        lines.append(
            f"  {name}: {sum(r['missed'] for r in mine)} missed of {configs}; false-collision "
            f"rate {false / max(free, 1):.4f}; {configs / cpu:,.0f} configurations per CPU s"
        )
    return lines


def ratio(rows: list[dict]) -> float:
    """spheres+exact over spheres-only throughput (CPU seconds, pooled over the rows)."""
    cpu = {}
    for name in ("spheres", "spheres+exact"):
        mine = [r for r in rows if r["method"] == name]
        cpu[name] = sum(r["configs"] / r["per_cpu_s"] for r in mine)
    return float(cpu["spheres"] / max(cpu["spheres+exact"], 1e-12)) if cpu["spheres"] else np.nan
