"""Rigid bodies built from boxes and cylinders: a trimesh for pictures, covering spheres for checks.

The built-in free flyers (the piano, the helicopter) are unions of a few primitives. Each
primitive is covered by spheres placed on a grid of cells, one sphere per cell, its radius the
cell's half-diagonal, so every point of the primitive lies inside some sphere: the sphere model
is conservative by construction (no fitting, no cache, instant on a fresh machine). The grid is
the coarsest one whose spheres stick out of the primitive by at most ``tolerance`` metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from torchplan._optional import require

if TYPE_CHECKING:  # trimesh is optional
    import trimesh

__all__ = ["Part", "body_mesh", "body_spheres", "box_part", "cylinder_part", "rpy_matrix"]


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """3x3 rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (radians)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


@dataclass(frozen=True)
class Part:
    """One primitive of a body, in the body frame.

    Attributes:
        kind: ``"box"`` (size = full side lengths x, y, z) or ``"cylinder"`` (size = height,
            radius; its axis is the local z axis, centred).
        size: metres, see ``kind``.
        pose: (4, 4) pose of the primitive's centre in the body frame.
        tolerance: metres (> 0): how far the covering spheres may stick out of the primitive.
    """

    kind: str
    size: tuple[float, ...]
    pose: np.ndarray
    tolerance: float = 0.06


def _pose(center: Sequence[float], rpy: Sequence[float]) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = rpy_matrix(*rpy)
    pose[:3, 3] = center
    return pose


def box_part(
    size: Sequence[float],
    center: Sequence[float],
    rpy: Sequence[float] = (0.0, 0.0, 0.0),
    tolerance: float = 0.06,
) -> Part:
    """A box of full side lengths ``size`` (m) centred at ``center``, turned by ``rpy``."""
    return Part("box", tuple(float(s) for s in size), _pose(center, rpy), float(tolerance))


def cylinder_part(
    height: float,
    radius: float,
    center: Sequence[float],
    rpy: Sequence[float] = (0.0, 0.0, 0.0),
    tolerance: float = 0.06,
) -> Part:
    """A solid cylinder along its local z axis, centred at ``center``, turned by ``rpy``."""
    return Part("cylinder", (float(height), float(radius)), _pose(center, rpy), float(tolerance))


def body_mesh(parts: list[Part]) -> trimesh.Trimesh:
    """The body as one ``trimesh.Trimesh`` (the primitives concatenated, not booleaned)."""
    trimesh = require("trimesh", "mesh", what="the body mesh of a rigid-body problem")

    meshes = []
    for part in parts:
        if part.kind == "box":
            mesh = trimesh.creation.box(extents=part.size)
        else:
            mesh = trimesh.creation.cylinder(radius=part.size[1], height=part.size[0], sections=32)
        mesh.apply_transform(part.pose)
        meshes.append(mesh)
    return trimesh.util.concatenate(meshes)


def _box_cells(half: np.ndarray, tolerance: float, max_cells: int = 24) -> np.ndarray:
    """Cells per axis (3,) of the fewest-sphere grid sticking out by at most ``tolerance``."""
    n = np.arange(1, max_cells + 1)
    grid = np.stack(np.meshgrid(n, n, n, indexing="ij"), -1).reshape(-1, 3)
    cell = half[None, :] / grid  # half sizes of a cell
    radius = np.linalg.norm(cell, axis=1)
    protrusion = radius - cell.min(1)
    ok = protrusion <= tolerance
    if not ok.any():  # the finest grid (protrusion shrinks with the cells)
        return np.full(3, max_cells)
    count = grid.prod(1).astype(float)
    score = np.where(ok, count + protrusion / (tolerance + 1.0), np.inf)
    return grid[int(np.argmin(score))]


def _box_spheres(size: Any, tolerance: float) -> np.ndarray:
    half = np.asarray(size, dtype=np.float64) / 2
    cells = _box_cells(half, tolerance)
    axes = [(np.arange(c) + 0.5) / c * 2 * h - h for c, h in zip(cells, half)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    radius = float(np.linalg.norm(half / cells))
    return np.concatenate([centres, np.full((len(centres), 1), radius)], 1)


def _cylinder_spheres(height: float, radius: float, tolerance: float) -> np.ndarray:
    half = height / 2
    if half >= radius / 2:
        # long: slabs along the axis, each covered by one sphere on the axis
        slab = math.sqrt(max((radius + tolerance) ** 2 - radius**2, 1e-12))
        n = max(1, math.ceil(half / slab))
        z = (np.arange(n) + 0.5) / n * height - half
        r = math.sqrt(radius**2 + (half / n) ** 2)
        return np.stack([np.zeros(n), np.zeros(n), z, np.full(n, r)], 1)
    # flat: annular sectors of the disc, each covered by one sphere in the mid-plane; the
    # farthest point of a sector from a point on its bisector is one of its four corners
    cell = math.sqrt(max(2.0 * (2.0 * half * tolerance + tolerance**2), 1e-12))
    rings = max(1, math.ceil(radius / cell))
    width = radius / rings
    rows = [[0.0, 0.0, 0.0, math.hypot(width, half)]]
    for j in range(1, rings):
        inner, outer = j * width, (j + 1) * width
        mid = (inner + outer) / 2
        count = max(3, math.ceil(2 * math.pi * mid / cell))
        step = 2 * math.pi / count
        centre = np.array([mid, 0.0])
        corners = np.array(
            [
                [rho * math.cos(a), rho * math.sin(a)]
                for rho in (inner, outer)
                for a in (-step / 2, step / 2)
            ]
        )
        r2 = float(np.linalg.norm(corners - centre, axis=1).max())
        r = math.hypot(r2, half)
        for i in range(count):
            a = (i + 0.5) * step
            rows.append([mid * math.cos(a), mid * math.sin(a), 0.0, r])
    return np.asarray(rows)


def body_spheres(parts: list[Part]) -> np.ndarray:
    """(S, 4) spheres (x, y, z, r) in the body frame covering every part (conservative)."""
    out = []
    for part in parts:
        if part.kind == "box":
            local = _box_spheres(part.size, part.tolerance)
        else:
            local = _cylinder_spheres(part.size[0], part.size[1], part.tolerance)
        centres = local[:, :3] @ part.pose[:3, :3].T + part.pose[:3, 3]
        out.append(np.concatenate([centres, local[:, 3:]], 1))
    return np.concatenate(out, 0)
