"""Test meshes at the scale and in the state users bring them: a 60-unit body of ~3.5k faces
built from primitives, with holes (not watertight), in units that are not metres."""

from __future__ import annotations

import numpy as np


def body_mesh(length: float = 60.0, holes: float = 0.02, seed: int = 0, detail: int = 1):
    """A plane-like rigid body: a fuselage cylinder, a nose sphere, wings and a tail (boxes), a
    ring and engine cylinders, concatenated (they intersect, as parts of scanned or modelled
    bodies do), ``holes`` of the faces removed at random, scaled so the longest extent is
    ``length``. About 3.4k faces (``detail=1``) or 10k (``detail=6``)."""
    import trimesh

    c = trimesh.creation
    parts = [
        c.cylinder(radius=0.08, height=0.9, sections=160 * detail),
        c.icosphere(subdivisions=3 + (detail > 1), radius=0.08).apply_translation([0, 0, 0.45]),
        c.box(extents=(0.9, 0.04, 0.15)).apply_translation([0, 0, 0.05]),
        c.box(extents=(0.3, 0.03, 0.08)).apply_translation([0, 0, -0.4]),
        c.box(extents=(0.02, 0.2, 0.08)).apply_translation([0, 0.1, -0.4]),
        c.annulus(r_min=0.09, r_max=0.12, height=0.04, sections=96).apply_translation([0, 0, -0.2]),
        c.cylinder(radius=0.04, height=0.25, sections=96).apply_translation([0.3, 0, 0.05]),
        c.cylinder(radius=0.04, height=0.25, sections=96).apply_translation([-0.3, 0, 0.05]),
    ]
    mesh = trimesh.util.concatenate(parts)
    rng = np.random.default_rng(seed)
    keep = rng.random(len(mesh.faces)) >= holes
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)
    mesh.apply_scale(length / float(np.ptp(mesh.vertices, axis=0).max()))
    return mesh


def main(argv: list[str] | None = None) -> int:
    """``python -m tests.robot.meshes [--detail N] [--length L]``: fit the body with default
    settings and print the fit's wall and cpu time, the process's peak resident memory, the
    lengths used, and the largest gap of 200k random surface points outside the spheres."""
    import argparse
    import resource
    import time

    import trimesh

    from torchplan.robot import SphereFitConfig, fit_spheres

    p = argparse.ArgumentParser(prog="python -m tests.robot.meshes")
    p.add_argument("--detail", type=int, default=1)
    p.add_argument("--length", type=float, default=60.0)
    args = p.parse_args(argv)
    mesh = body_mesh(length=args.length, detail=args.detail)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    wall, cpu = time.perf_counter(), time.process_time()
    fit = fit_spheres(mesh, SphereFitConfig(cache=False))
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    pts, _ = trimesh.sample.sample_surface(mesh, 200_000, seed=7)
    pts = np.concatenate([pts, mesh.vertices])
    gap = np.full(len(pts), np.inf)
    for s in range(0, len(fit.spheres), 16):
        sp = fit.spheres[s : s + 16]
        gap = np.minimum(
            gap, (np.linalg.norm(pts[:, None] - sp[None, :, :3], axis=-1) - sp[:, 3]).min(1)
        )
    r = fit.report
    print(
        f"faces {len(mesh.faces)}, watertight {mesh.is_watertight}, extent {args.length:g}, "
        f"unit {r.unit:.4g}\n"
        f"tolerance {r.tolerance:.4g}, offset {r.offset:.4g}, spacing {r.spacing:.4g}\n"
        f"spheres {r.num_spheres}, certified bound {r.protrusion_bound:.4g}, sampled "
        f"{r.max_protrusion:.4g}, largest gap of 200k random surface points {gap.max():.4g}\n"
        f"fit: wall {wall:.1f} s, cpu {cpu:.1f} s; peak resident {peak:.0f} MB (before the "
        f"fit {before:.0f} MB)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
