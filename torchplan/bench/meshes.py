"""``torchplan bench prm --sections meshes``: mesh worlds at real scale, against FCL.

On generated apartments of open triangle meshes (``_mesh_scenes.apartment_mesh``: the piano
mover's rooms, 12 x 6 x 2.7 m, at growing triangle counts) and, with ``--omplapp DIR``, on the
OMPL.app problems of a resources folder (``DIR/*.cfg``):

- **queries**: closest-point libraries on the largest scene (points near the surface and
  uniform in the box): Warp's BVH (distance; distance and winding number), trimesh's
  proximity query, python-fcl's distance, libigl's when installed; points/s and the largest
  error against an exact brute-force distance on a subset.
- **build**: ``World(meshes=[scene], mesh_mode=...)`` in a fresh process each: wall and CPU
  seconds and peak resident memory, for the grid (``--mesh-resolution``, 2 cm) and exact modes.
- **checks**: ``is_valid`` of the piano (56 spheres) on random configurations, beside the same
  checker on the piano's box world, interleaved, medians; false-free (the checker says free,
  FCL's mesh-mesh test says colliding) and false-collision counts on ``--mesh-fcl``
  configurations (10,000).
- **piano**: the mesh piano mover's problem written as an OMPL.app problem (``.cfg`` and STL
  files) on the largest scene, read back by ``tp.scenes.load_omplapp``, solved by the lazy
  PRM; the path is densified to 1 cm / 0.01 rad steps and every state checked by FCL.
- **omplapp** (with ``--omplapp``): each problem: load time (the robot covered by coarse
  conservative spheres, ``_mesh_scenes.cover_spheres``), and the states of its ``.path``
  solution checked by the checker and by FCL (lengths times ``--omplapp-scale``).

The machine's load average is recorded beside the numbers: the timings are wall-clock.
"""

from __future__ import annotations

import math
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch

from torchplan._report import format_table, peak_rss_mb, run_isolated

__all__ = ["build_world", "densify", "run_meshes"]

PIANO_BOUNDS = [[0.3, 0.3, 0.3], [11.7, 5.7, 2.4]]


def _load() -> list[float]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        return []


def build_world(triangles: int, mode: str, resolution: float, seed: int = 0) -> dict:
    """Build one apartment world (run in a fresh process by :func:`run_isolated`)."""
    import torchplan as tp
    from torchplan.bench._mesh_scenes import apartment_mesh

    mesh = apartment_mesh(triangles, seed=seed)
    before = peak_rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    world = tp.World(meshes=[mesh], grid_resolution=resolution, mesh_mode=mode)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "triangles": len(mesh.faces),
        "mode": world.mesh_mode,
        "build_s": wall,
        "build_cpu_s": cpu,
        "rss_before_mb": before,
        "watertight": bool(mesh.is_watertight),
    }


def _piano_robot(device: str):
    import torchplan as tp
    from torchplan.scenes._bodies import body_spheres
    from torchplan.scenes._rigid import piano_parts

    return tp.Robot.free_flyer(body_spheres(piano_parts()), PIANO_BOUNDS).to(device=device)


def _rate(checker, q: torch.Tensor) -> float:
    """Seconds of one ``is_valid`` call (synchronised)."""
    t0 = time.perf_counter()
    checker.is_valid(q)
    if q.device.type == "cuda":
        torch.cuda.synchronize(q.device)
    return time.perf_counter() - t0


def _checks(scene, world, robot, boxes, args, device: str) -> dict:
    """is_valid throughput beside the box world, and false-free / false-collision counts."""
    import torchplan as tp
    from torchplan.bench._mesh_scenes import piano_body_mesh
    from torchplan.collision.oracle import MeshOracle

    checker = tp.CollisionChecker(robot, world)
    box_checker = tp.CollisionChecker(robot, boxes)
    gen = torch.Generator().manual_seed(args.seed)
    lo, hi = robot.lower.cpu(), robot.upper.cpu()
    batch = args.mesh_batch if world.mesh_mode == "grid" else max(1, args.mesh_batch // 10)
    q = (lo + (hi - lo) * torch.rand(batch, 6, generator=gen)).to(device, robot.lower.dtype)
    warm = time.perf_counter()
    checker.is_valid(q)
    box_checker.is_valid(q)
    warm = time.perf_counter() - warm
    mesh_t, box_t = [], []
    for _ in range(args.mesh_reps):  # interleaved, so both see the same load
        mesh_t.append(_rate(checker, q))
        box_t.append(_rate(box_checker, q))
    n_fcl = args.mesh_fcl if world.mesh_mode == "grid" else min(args.mesh_fcl, 2000)
    qf = (lo + (hi - lo) * torch.rand(n_fcl, 6, generator=gen)).to(device, robot.lower.dtype)
    free = checker.is_valid(qf).cpu().numpy()
    oracle = MeshOracle(robot, {"body": piano_body_mesh(0)})
    oracle.set_world(meshes=[scene])
    hit, _ = oracle.check(qf, self_collision=False)
    return {
        "spheres": robot.num_spheres,
        "batch": batch,
        "warm_s": warm,
        "configs_per_s": batch / statistics.median(mesh_t),
        "box_world_configs_per_s": batch / statistics.median(box_t),
        "fcl_configs": n_fcl,
        "false_free": int((free & hit).sum()),
        "false_collisions": int((~free & ~hit).sum()),
        "fcl_colliding": int(hit.sum()),
    }


def densify(q: torch.Tensor, step: float = 0.01, angle_step: float = 0.01) -> torch.Tensor:
    """A free-flyer path (L, 6) with every segment cut so that no coordinate moves more than
    ``step`` m (x, y, z) or ``angle_step`` rad (yaw, pitch, roll; yaw and roll the short way)."""
    q = q.detach().cpu().double()
    delta = q[1:] - q[:-1]
    wrap = torch.tensor([False, False, False, True, False, True])
    delta[:, wrap] = torch.remainder(delta[:, wrap] + math.pi, 2 * math.pi) - math.pi
    scale = torch.tensor([step] * 3 + [angle_step] * 3, dtype=q.dtype)
    pieces = torch.ceil((delta.abs() / scale).amax(1)).clamp_min(1).long()
    out = [q[:1]]
    for i in range(delta.shape[0]):  # reporting only: a few hundred segments
        t = torch.arange(1, int(pieces[i]) + 1, dtype=q.dtype).unsqueeze(1) / pieces[i]
        out.append(q[i] + t * delta[i])
    return torch.cat(out)


def _piano(args, device: str, log) -> dict:
    """The mesh piano mover's problem, from a .cfg, solved and checked by FCL."""
    import torchplan as tp
    from torchplan.bench._mesh_scenes import write_piano_cfg
    from torchplan.collision.oracle import MeshOracle

    triangles = max(args.mesh_sizes)
    with tempfile.TemporaryDirectory() as folder:
        cfg, spheres = write_piano_cfg(folder, triangles, seed=args.seed)
        t0 = time.perf_counter()
        problem = tp.scenes.load_omplapp(
            cfg,
            robot_spheres=spheres,
            grid_resolution=args.mesh_resolution,
            mesh_mode="grid",
            device=device,
        )
        load_s = time.perf_counter() - t0
    config = tp.PRMConfig(
        num_samples=args.piano_samples, k=args.k, lazy=True, seed=args.seed, time_limit=300.0
    )
    t0 = time.perf_counter()
    result = problem.prm(config).plan(problem.start, problem.goal)
    plan_s = time.perf_counter() - t0
    out = {"triangles": triangles, "load_s": load_s, "plan_s": plan_s}
    out["solved"] = bool(result.success.reshape(-1)[0])
    if out["solved"]:
        path = result.paths()[0]
        dense = densify(path)
        oracle = MeshOracle(problem.robot, {"body": problem.info["body_mesh"]})
        oracle.set_world(meshes=[problem.info["world_mesh"]])
        hit, _ = oracle.check(dense, self_collision=False)
        out.update(
            waypoints=int(path.shape[0]),
            dense_states=int(dense.shape[0]),
            fcl_colliding_states=int(hit.sum()),
            path_is_valid=bool(problem.path_is_valid(path)),
        )
    log(format_table([out]))
    return out


def _omplapp(args, device: str, log) -> list[dict]:
    """OMPL.app problems with a .path: their states checked by the checker and by FCL."""
    import torchplan as tp
    from torchplan.bench._mesh_scenes import cover_spheres
    from torchplan.collision.oracle import MeshOracle

    rows = []
    for cfg in sorted(Path(args.omplapp).glob("*.cfg")):
        path_file = cfg.with_suffix(".path")
        row: dict[str, object] = {"problem": cfg.stem}
        try:
            t0 = time.perf_counter()
            spec = tp.scenes.read_omplapp_cfg(cfg)
            body, _ = tp.scenes.read_omplapp_mesh(
                spec["robot"], centre=True, scale=args.omplapp_scale
            )
            problem = tp.scenes.load_omplapp(
                cfg,
                scale=args.omplapp_scale,
                robot_spheres=cover_spheres(body),
                grid_resolution=args.mesh_resolution,
                device=device,
            )
            row["load_s"] = time.perf_counter() - t0
            row["triangles"] = len(problem.info["world_mesh"].faces)
            row["mode"] = problem.world.mesh_mode
            row["spheres"] = problem.robot.num_spheres
            if path_file.is_file():
                states = tp.scenes.read_omplapp_path(path_file, scale=args.omplapp_scale)
                states = states.to(device=device, dtype=problem.start.dtype)
                row["path_states"] = int(states.shape[0])
                row["valid_states"] = int(problem.is_valid(states).sum())
                oracle = MeshOracle(problem.robot, {"body": problem.info["body_mesh"]})
                oracle.set_world(meshes=[problem.info["world_mesh"]])
                hit, _ = oracle.check(states, self_collision=False)
                row["fcl_colliding_states"] = int(hit.sum())
        except (tp.errors.InputError, RuntimeError, MemoryError) as exc:
            row["error"] = f"{type(exc).__name__}: {exc}"[:200]
        rows.append(row)
        log(f"  {row}")
    return rows


def _queries(scene, log) -> list[dict]:
    """Closest-point libraries on one scene: points/s and error against brute force."""
    from torchplan.bench._mesh_queries import compare_libraries

    rows = compare_libraries(scene)
    log(format_table(rows))
    return rows


def run_meshes(args, device: str, log) -> dict:
    """The meshes section (see the module docstring)."""
    import torchplan as tp
    from torchplan.bench._mesh_scenes import apartment_mesh
    from torchplan.scenes._rigid import apartment_boxes

    out: dict = {"load_before": _load(), "resolution_m": args.mesh_resolution}
    log(f"\nmeshes ({device}): apartments of {args.mesh_sizes} triangles, load {_load()}")
    largest = apartment_mesh(max(args.mesh_sizes), seed=args.seed)
    out["queries"] = _queries(largest, log)
    builds, checks = [], []
    robot = _piano_robot(device)
    boxes = tp.World(cuboids=apartment_boxes(), device=device)
    modes = ["grid", "exact"] if tp.world.warp_available() else ["grid"]
    for n in args.mesh_sizes:
        scene = apartment_mesh(n, seed=args.seed)
        for mode in modes:
            row = run_isolated(
                "torchplan.bench.meshes:build_world",
                {"triangles": n, "mode": mode, "resolution": args.mesh_resolution},
            )
            row["load"] = _load()
            builds.append(row)
            log(
                f"  build {n:>7} triangles, {mode:5}: {row['build_s']:.1f} s "
                f"({row['build_cpu_s']:.1f} s CPU), peak {row['peak_rss_mb']:.0f} MB"
            )
            world = tp.World(
                meshes=[scene], grid_resolution=args.mesh_resolution, mesh_mode=mode, device=device
            )
            c = {"triangles": len(scene.faces), "mode": mode}
            c.update(_checks(scene, world, robot, boxes, args, device))
            c["load"] = _load()
            checks.append(c)
            log(
                f"  checks {mode:5}: {c['configs_per_s']:,.0f} configs/s (box world "
                f"{c['box_world_configs_per_s']:,.0f}), false free {c['false_free']} of "
                f"{c['fcl_colliding']} colliding ({c['fcl_configs']} configurations)"
            )
    out["build"], out["checks"] = builds, checks
    log(format_table(builds))
    log(format_table(checks))
    if not args.quick:
        out["piano"] = _piano(args, device, log)
    if args.omplapp:
        out["omplapp"] = _omplapp(args, device, log)
    out["load_after"] = _load()
    return out
