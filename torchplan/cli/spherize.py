"""``torchplan spherize robot.urdf -o spheres.yml``: fit conservative spheres to a URDF's links.

Prints, per link, the sphere count, the largest distance of the collision surface outside the
spheres (sampled, and the certified bound over the whole surface), and the volume the spheres
add outside the mesh; ``--compare`` measures other sphere models (a spherized URDF or a sphere
YAML) against the same meshes, e.g. a published model::

    torchplan spherize panda.urdf -o panda_spheres.yml --compare panda_spherized.urdf
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

__all__ = ["main"]


def _parser(prog: str) -> argparse.ArgumentParser:
    from torchplan.robot._fit import SphereFitConfig

    d = SphereFitConfig()
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    p.add_argument("urdf", help="the robot's URDF (collision meshes or primitives)")
    p.add_argument("-o", "--output", help="write the fitted spheres here (cuRobo-layout YAML)")
    p.add_argument(
        "--tolerance", type=float, default=None, help="m (default: 1 mm for metre-scale meshes)"
    )
    p.add_argument(
        "--offset", type=float, default=None, help="m (default: 30 mm for metre-scale meshes)"
    )
    p.add_argument(
        "--offset-fraction",
        type=float,
        default=d.offset_fraction,
        help="offset cap as a fraction of a link's size (default %(default)s)",
    )
    p.add_argument(
        "--link-offset",
        action="append",
        default=[],
        metavar="LINK=M",
        help="a tighter (or looser) offset for one link, m; repeatable (e.g. the gripper's "
        "links, which come close to grasped objects)",
    )
    p.add_argument("--spacing", type=float, default=None, help="surface sample spacing, m")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--no-cache", action="store_true", help="refit even if cached")
    p.add_argument(
        "--compare",
        action="append",
        default=[],
        metavar="FILE",
        help="also measure this sphere model (spherized .urdf or .yml); repeatable",
    )
    p.add_argument(
        "--package-dir",
        action="append",
        default=[],
        metavar="NAME=DIR",
        help="where package://NAME/ points; repeatable",
    )
    p.add_argument(
        "--mesh-root",
        action="append",
        default=None,
        metavar="DIR",
        help="refuse collision meshes outside this folder; repeatable",
    )
    p.add_argument("--header", default="", help="extra comment line(s) for the YAML header")
    p.add_argument("--json", help="also write the per-link reports here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return p


def _row(model: str, link: str, report) -> dict:
    return {
        "model": model,
        "link": link,
        "spheres": report.num_spheres,
        "protrusion_mm": 1e3 * report.max_protrusion,
        "bound_mm": 1e3 * report.protrusion_bound,
        "excess": report.excess_ratio,
        "uncovered": report.uncovered_volume / report.mesh_volume
        if report.mesh_volume > 0
        else float("nan"),
        "mesh_cm3": 1e6 * report.mesh_volume,
    }


def _total(model: str, rows: list[dict], reports: list) -> dict:
    mesh = sum(r.mesh_volume for r in reports)
    return {
        "model": model,
        "link": "(all)",
        "spheres": sum(r.num_spheres for r in reports),
        "protrusion_mm": max(row["protrusion_mm"] for row in rows),
        "bound_mm": max(row["bound_mm"] for row in rows),
        "excess": sum(r.excess_volume for r in reports) / mesh if mesh > 0 else float("nan"),
        "uncovered": sum(r.uncovered_volume for r in reports) / mesh if mesh > 0 else float("nan"),
        "mesh_cm3": 1e6 * mesh,
    }


def _length(value: float, unit: float) -> str:
    """A length for the summary: in mm for metre-scale meshes, else in the mesh's units."""
    return f"{value * 1e3:g} mm" if unit == 1.0 else f"{value:g} (mesh units)"


def _lengths_text(reports: list) -> str:
    """The tolerance (and spacing) the fits used, one value or a range over the links."""
    parts = []
    for name in ("tolerance", "spacing"):
        values = sorted({(getattr(r, name), r.unit) for r in reports})
        lo, hi = values[0], values[-1]
        text = _length(*lo) if lo == hi else f"{_length(*lo)} to {_length(*hi)}"
        parts.append(f"{name} {text}")
    return ", ".join(parts)


def _setup(args, prog: str):
    """Parse the options and read the URDF, its meshes and the models to compare.

    Returns (config, description, meshes, other models, per-link offsets, per-link configs);
    raises InputError for bad input.
    """
    from torchplan.errors import InputError
    from torchplan.robot._fit import SphereFitConfig
    from torchplan.robot._spheres import read_sphere_file
    from torchplan.robot._urdf import load_collision_mesh, parse_urdf

    try:
        package_dirs = dict(item.split("=", 1) for item in args.package_dir)
    except ValueError:
        raise InputError("--package-dir expects NAME=DIR") from None
    try:
        link_offsets = {
            name: float(value) for name, value in (s.split("=", 1) for s in args.link_offset)
        }
    except ValueError:
        raise InputError(f"--link-offset expects LINK=METRES, got {args.link_offset}") from None
    config = SphereFitConfig(
        tolerance=args.tolerance,
        offset=args.offset,
        offset_fraction=args.offset_fraction,
        spacing=args.spacing,
        seed=args.seed,
        cache=not args.no_cache,
    )
    desc = parse_urdf(args.urdf, package_dirs=package_dirs, mesh_roots=args.mesh_root, what=prog)
    meshes = {
        link: load_collision_mesh(geoms, link, prog) for link, geoms in desc.collisions.items()
    }
    others = {path: read_sphere_file(path) for path in args.compare}
    unknown = sorted(set(link_offsets) - set(meshes))
    if unknown:
        raise InputError(
            f"--link-offset: no collision geometry on link(s) {', '.join(unknown)}; "
            f"links with geometry: {', '.join(meshes)}"
        )
    link_configs = {
        link: dataclasses.replace(config, offset=link_offsets[link])
        if link in link_offsets
        else config
        for link in meshes
    }
    return config, desc, meshes, others, link_offsets, link_configs


def _fit_links(meshes: dict, link_configs: dict, show_progress: bool):
    """Fit every link, link by link under a progress bar: (model, reports, rows)."""
    from torchplan._report import progress
    from torchplan.robot._fit import fit_spheres

    model, reports, rows = {}, [], []
    for link in progress(meshes, desc="fitting links", total=len(meshes), enabled=show_progress):
        fit = fit_spheres(meshes[link], link_configs[link])
        model[link] = fit.spheres
        reports.append(fit.report)
        rows.append(_row("fitted", link, fit.report))
    return model, reports, rows


def _compare(meshes: dict, others: dict, spacing: float | None):
    """Rows and total rows of each other sphere model measured against the same meshes."""
    from torchplan.robot._fit import evaluate_spheres

    rows, totals = [], []
    for path, spheres in others.items():
        name = Path(path).name
        o_rows, o_reports = [], []
        for link, mesh in meshes.items():
            report = evaluate_spheres(mesh, spheres.get(link, []), spacing=spacing)
            o_reports.append(report)
            o_rows.append(_row(name, link, report))
        rows += o_rows
        totals.append(_total(name, o_rows, o_reports))
    return rows, totals


def _header(args, desc, config, model: dict, reports: list, link_offsets: dict) -> str:
    offset = "default" if config.offset is None else f"{config.offset:g} m"
    return "\n".join(
        [
            f"Sphere model of {desc.name!r}, fitted by torchplan spherize "
            "(torchplan.robot.fit_spheres)",
            f"from the collision geometry of {Path(args.urdf).name}.",
            "Conservative: every point of each link's collision surface lies within the "
            f"tolerance of its spheres (certified bound, not sampled): {_lengths_text(reports)}.",
            f"offset {offset}, offset_fraction {config.offset_fraction:g}, "
            f"spheres {sum(len(v) for v in model.values())}.",
            *(
                [
                    "offset per link: "
                    + ", ".join(f"{k} {v:g} m" for k, v in sorted(link_offsets.items()))
                    + "."
                ]
                if link_offsets
                else []
            ),
            *([args.header] if args.header else []),
        ]
    )


def main(argv: list[str] | None = None, prog: str = "torchplan spherize") -> int:
    from torchplan._report import format_table
    from torchplan.errors import InputError
    from torchplan.robot._spheres import write_sphere_yaml

    args = _parser(prog).parse_args(argv)
    try:
        config, desc, meshes, others, link_offsets, link_configs = _setup(args, prog)
        if not meshes:
            raise InputError(f"{args.urdf} has no collision geometry")
        start = time.perf_counter()
        model, reports, rows = _fit_links(meshes, link_configs, not args.no_progress)
        elapsed = time.perf_counter() - start
    except InputError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    other_rows, other_totals = _compare(meshes, others, args.spacing)
    all_rows = rows + other_rows
    total_rows = [_total("fitted", rows, reports), *other_totals]
    print(
        f"spheres of {desc.name!r} ({args.urdf}); {_lengths_text(reports)}, offset "
        f"{'default' if config.offset is None else _length(config.offset, 1.0)} (at most "
        f"{config.offset_fraction:g} of a link's size)"
        f"{''.join(f'; {k} {v * 1e3:g} mm' for k, v in link_offsets.items())}; "
        f"fitted in {elapsed:.1f} s"
    )
    print(
        "protrusion: largest distance of a surface sample outside the spheres; bound: certified "
        "over the whole surface; excess: volume in spheres outside the mesh / mesh volume; "
        "uncovered: mesh volume outside the spheres / mesh volume"
    )
    print(format_table(all_rows + total_rows))
    if args.output:
        header = _header(args, desc, config, model, reports, link_offsets)
        write_sphere_yaml(args.output, model, header=header)
        print(f"wrote {args.output}")
    if args.json:
        Path(args.json).write_text(json.dumps(all_rows + total_rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
