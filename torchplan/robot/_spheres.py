"""Sphere models of a robot's links: read from a spherized URDF or a cuRobo-layout YAML, written
back as YAML.

A sphere model is a ``dict[str, np.ndarray]``: link name -> (K, 4) float64 rows (x, y, z, r),
centres in the link frame, metres.

YAML layout (as cuRobo's robot files)::

    collision_spheres:
      panda_link0:
        - center: [0.0, 0.0, 0.05]
          radius: 0.08

``collision_spheres`` may sit at the top level or under ``robot_cfg: kinematics:``; its value
may also be the name of another YAML file (relative to this one) holding that mapping.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from torchplan.errors import MAX_COORDINATE, SphereSpecError

__all__ = ["read_sphere_file", "read_sphere_yaml", "read_spherized_urdf", "write_sphere_yaml"]

SphereModel = dict[str, np.ndarray]


def check_sphere_rows(rows: np.ndarray, link: str, source: str) -> np.ndarray:
    """Raise SphereSpecError unless ``rows`` are (K, 4) finite (x, y, z, r) with r > 0 and
    every value within ``MAX_COORDINATE``."""
    if rows.ndim != 2 or rows.shape[1] != 4:
        raise SphereSpecError(f"{source}: spheres of link {link!r} must be (x, y, z, r) rows")
    if not np.isfinite(rows).all() or (rows.size and np.abs(rows).max() > MAX_COORDINATE):
        raise SphereSpecError(
            f"{source}: link {link!r} has a non-finite or out-of-range sphere centre or radius"
        )
    bad = rows[:, 3] <= 0
    if bad.any():
        raise SphereSpecError(
            f"{source}: link {link!r} has {int(bad.sum())} sphere(s) with radius <= 0 "
            f"(e.g. {rows[bad][0, 3]}); radii must be positive"
        )
    return rows


def read_spherized_urdf(path: str | os.PathLike) -> SphereModel:
    """The ``<collision><geometry><sphere radius>`` elements (with their ``<origin xyz>``) of a
    URDF, per link. Links whose collision geometry is not all spheres raise SphereSpecError.
    """
    from torchplan.robot._urdf import parse_xml

    source = str(path)
    root = parse_xml(path, "sphere file", SphereSpecError)
    model: SphereModel = {}
    for link in root.iter("link"):
        name = link.get("name")
        rows = []
        for col in link.findall("collision"):
            geom = col.find("geometry")
            sphere = geom.find("sphere") if geom is not None else None
            if sphere is None:
                kinds = [g.tag for g in geom] if geom is not None else []
                raise SphereSpecError(
                    f"sphere file {source!r}: link {name!r} has non-sphere collision geometry "
                    f"{kinds}; a spherized URDF must use <sphere> only"
                )
            origin = col.find("origin")
            xyz = [0.0, 0.0, 0.0]
            if origin is not None and origin.get("xyz"):
                xyz = [float(v) for v in origin.get("xyz").split()]
            try:
                radius = float(sphere.get("radius"))
            except (TypeError, ValueError):
                raise SphereSpecError(
                    f"sphere file {source!r}: link {name!r} has a <sphere> without a radius"
                ) from None
            rows.append([*xyz, radius])
        if rows:
            model[name] = check_sphere_rows(np.asarray(rows, dtype=np.float64), name, source)
    return model


def read_sphere_yaml(path: str | os.PathLike) -> SphereModel:
    """A cuRobo-layout sphere YAML (see the module docstring)."""
    import yaml

    path = Path(path)
    source = str(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise SphereSpecError(f"sphere file {source!r} does not parse as YAML: {exc}") from exc
    spheres = None
    if isinstance(data, dict):
        spheres = data.get("collision_spheres")
        if spheres is None:
            spheres = (data.get("robot_cfg") or {}).get("kinematics", {}).get("collision_spheres")
    if isinstance(spheres, str):
        return read_sphere_yaml(path.parent / spheres)
    if not isinstance(spheres, dict):
        raise SphereSpecError(
            f"sphere file {source!r}: expected a 'collision_spheres' mapping of link -> "
            "[{center: [x, y, z], radius: r}, ...]"
        )
    model: SphereModel = {}
    for link, entries in spheres.items():
        rows = []
        for entry in entries or []:
            try:
                centre = [float(v) for v in entry["center"]]
                radius = float(entry["radius"])
            except (KeyError, TypeError, ValueError):
                raise SphereSpecError(
                    f"sphere file {source!r}: link {link!r} has an entry {entry!r}; expected "
                    "{center: [x, y, z], radius: r}"
                ) from None
            if len(centre) != 3:
                raise SphereSpecError(
                    f"sphere file {source!r}: link {link!r} has a centre of {len(centre)} values"
                )
            rows.append([*centre, radius])
        if rows:
            model[str(link)] = check_sphere_rows(
                np.asarray(rows, dtype=np.float64), str(link), source
            )
    return model


def read_sphere_file(path: str | os.PathLike) -> SphereModel:
    """A sphere model from a ``.urdf``/``.xml`` (spherized URDF) or ``.yml``/``.yaml`` file."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise SphereSpecError(f"sphere file {str(path)!r} does not exist")
    if path.suffix.lower() in (".urdf", ".xml"):
        return read_spherized_urdf(path)
    if path.suffix.lower() in (".yml", ".yaml"):
        return read_sphere_yaml(path)
    raise SphereSpecError(
        f"sphere file {str(path)!r}: expected a .urdf (spherized URDF) or .yml/.yaml file"
    )


def _round_up(value: float, decimals: int) -> float:
    scale = 10.0**decimals
    return math.ceil(value * scale) / scale


def write_sphere_yaml(
    path: str | os.PathLike, model: SphereModel, header: str = "", decimals: int = 6
) -> None:
    """Write a sphere model as cuRobo-layout YAML.

    Centres are rounded to ``decimals``; radii are rounded *up* and grown by the centre's
    rounding error, so a conservative model stays conservative once written.
    """
    half_ulp = 0.5 * 10.0 ** (-decimals) * math.sqrt(3.0)
    lines = [f"# {line}".rstrip() for line in header.splitlines()] if header else []
    lines.append("collision_spheres:")
    for link, rows in model.items():
        lines.append(f"  {link}:")
        for x, y, z, r in np.asarray(rows, dtype=np.float64):
            centre = ", ".join(f"{round(float(v), decimals):.{decimals}f}" for v in (x, y, z))
            radius = _round_up(float(r) + half_ulp, decimals)
            lines.append(f"    - center: [{centre}]")
            lines.append(f"      radius: {radius:.{decimals}f}")
    Path(path).write_text("\n".join(lines) + "\n")
