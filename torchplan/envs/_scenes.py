"""Procedural scenes, drawn as batches: MotionBenchMaker-like tables, shelves and cages for the
Panda, rooms with a doorway for the piano, disc fields for the planar disc robot.

Each generator is a pure function of a block of uniform numbers ``u: (n, D)`` in [0, 1), one row
per scene, so a scene is reproducible from its seed and episode number (see ``_core.draw``) and a
batch of any size is drawn in a fixed number of tensor ops, with no loop over scenes. Every
scene of a kind has the same number of box (disc) slots; unused slots are inert.

Sizes are metres. The Panda stands at the world origin, z up, on a floor whose top is 6 cm
below its base (its base spheres reach 5 cm below it).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from torchplan.envs._kernels import FAR, BoxScenes, DiscScenes
from torchplan.errors import InputError, describe

__all__ = [
    "PANDA_SCENE_TYPES",
    "load_discs",
    "piano_body_spheres",
    "random_discs",
    "random_panda_scenes",
    "random_piano_rooms",
]

PANDA_SCENE_TYPES = ("table", "shelf", "cage")
PANDA_NUM_BOXES = 8
PANDA_UNIFORMS = 40
FLOOR_TOP = -0.06

PIANO_NUM_BOXES = 12
PIANO_UNIFORMS = 14
# room of the piano: the body's origin stays in these bounds (x, y, z)
PIANO_BOUNDS = ((-2.0, -1.25, 0.35), (2.0, 1.25, 1.2))
_ROOM_HALF = (2.6, 1.75)  # inner half size of the room's walls, x and y
_ROOM_HEIGHT = 1.6


def _lerp(u: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    return lo + (hi - lo) * u


def _box(cx, cy, cz, hx, hy, hz) -> torch.Tensor:
    """Stack per-scene columns (n,) (or floats) into (n, 6) box rows."""
    cols = [cx, cy, cz, hx, hy, hz]
    n = next(c.shape[0] for c in cols if isinstance(c, torch.Tensor))
    ref = next(c for c in cols if isinstance(c, torch.Tensor))
    return torch.stack(
        [c if isinstance(c, torch.Tensor) else ref.new_full((n,), c) for c in cols], 1
    )


def _inert(n: int, like: torch.Tensor) -> torch.Tensor:
    row = like.new_tensor([FAR, FAR, FAR, 0.0, 0.0, 0.0])
    return row.expand(n, 6)


def _objects_on(u, x_lo, x_hi, y_mid, y_half, z_top):
    """A small box standing on a surface: uniforms u (n, 5); surface spans x in [x_lo, x_hi],
    y in y_mid +- y_half, top at z_top."""
    hx, hy, hz = _lerp(u[:, 0], 0.02, 0.05), _lerp(u[:, 1], 0.02, 0.05), _lerp(u[:, 2], 0.04, 0.1)
    cx = x_lo + hx + u[:, 3] * (x_hi - x_lo - 2 * hx).clamp_min(0)
    cy = y_mid - y_half + hy + u[:, 4] * (2 * y_half - 2 * hy).clamp_min(0)
    return _box(cx, cy, z_top + hz, hx, hy, hz)


def _table(u: torch.Tensor) -> torch.Tensor:
    x0, depth = _lerp(u[:, 0], 0.3, 0.5), _lerp(u[:, 1], 0.4, 0.7)
    half_w, top = _lerp(u[:, 2], 0.3, 0.6), _lerp(u[:, 3], 0.0, 0.35)
    y0 = _lerp(u[:, 4], -0.2, 0.2)
    t = 0.02
    boxes = [_box(x0 + depth / 2, y0, top - t, depth / 2, half_w, t)]
    leg_half_h = (top - 2 * t - FLOOR_TOP) / 2
    for leg_x in (x0 + 0.03, x0 + depth - 0.03):
        for side in (-1.0, 1.0):
            boxes.append(
                _box(
                    leg_x,
                    y0 + side * (half_w - 0.03),
                    FLOOR_TOP + leg_half_h,
                    0.025,
                    0.025,
                    leg_half_h,
                )
            )
    for k in range(2):
        v = u[:, 10 + 5 * k : 15 + 5 * k]
        boxes.append(_objects_on(v, x0 + 0.03, x0 + depth - 0.03, y0, half_w - 0.03, top))
    return torch.stack(boxes, 1)


def _shelf(u: torch.Tensor) -> torch.Tensor:
    x0, depth = _lerp(u[:, 0], 0.45, 0.7), _lerp(u[:, 1], 0.25, 0.4)
    half_w, bottom = _lerp(u[:, 2], 0.3, 0.5), _lerp(u[:, 3], 0.0, 0.3)
    y0, gap = _lerp(u[:, 4], -0.2, 0.2), _lerp(u[:, 5], 0.25, 0.35)
    t = 0.015
    cx = x0 + depth / 2
    boxes = [_box(cx, y0, bottom + k * gap, depth / 2, half_w, t) for k in range(3)]
    for side in (-1.0, 1.0):
        boxes.append(_box(cx, y0 + side * (half_w + t), bottom + gap, depth / 2, t, gap + t))
    boxes.append(_box(x0 + depth + t, y0, bottom + gap, t, half_w + 2 * t, gap + t))
    level = (u[:, 6] < 0.5).to(u.dtype)  # the object stands on the bottom or middle board
    boxes.append(
        _objects_on(
            u[:, 10:15], x0 + 0.03, x0 + depth - 0.03, y0, half_w - 0.03, bottom + level * gap + t
        )
    )
    return torch.stack(boxes, 1)


def _cage(u: torch.Tensor) -> torch.Tensor:
    x0, depth = _lerp(u[:, 0], 0.4, 0.6), _lerp(u[:, 1], 0.3, 0.45)
    half_w, bottom = _lerp(u[:, 2], 0.2, 0.35), _lerp(u[:, 3], 0.0, 0.3)
    y0, height = _lerp(u[:, 4], -0.2, 0.2), _lerp(u[:, 5], 0.3, 0.45)
    t = 0.015
    cx = x0 + depth / 2
    boxes = [
        _box(cx, y0, bottom, depth / 2, half_w, t),
        _box(cx, y0, bottom + height, depth / 2, half_w, t),
        _box(x0 + depth + t, y0, bottom + height / 2, t, half_w + 2 * t, height / 2 + t),
    ]
    for side in (-1.0, 1.0):
        boxes.append(
            _box(cx, y0 + side * (half_w + t), bottom + height / 2, depth / 2, t, height / 2 + t)
        )
    boxes.append(
        _objects_on(u[:, 10:15], x0 + 0.03, x0 + depth - 0.03, y0, half_w - 0.03, bottom + t)
    )
    boxes.append(_inert(u.shape[0], u))
    return torch.stack(boxes, 1)


_PANDA_GENERATORS = {"table": _table, "shelf": _shelf, "cage": _cage}


def random_panda_scenes(
    u: torch.Tensor, scene_types: tuple[str, ...] = PANDA_SCENE_TYPES, yaw_range: float = math.pi
) -> BoxScenes:
    """Panda scenes from uniforms u (n, 40): a floor plus one table (with 2 objects on it),
    bookshelf (3 boards, one object) or cage (open front, one object inside), of random size,
    height and distance, turned by a yaw in [-yaw_range, yaw_range] about the robot's base.

    Returns :class:`BoxScenes` with 8 boxes per scene.
    """
    n = u.shape[0]
    kind = (u[:, 38] * len(scene_types)).long().clamp_max(len(scene_types) - 1)
    floor = u.new_tensor([0.0, 0.0, FLOOR_TOP - 0.05, 2.0, 2.0, 0.05]).expand(n, 1, 6)
    body = torch.zeros(n, PANDA_NUM_BOXES - 1, 6, dtype=u.dtype, device=u.device)
    for k, name in enumerate(scene_types):  # a loop over the 3 kinds, not over scenes
        body = torch.where((kind == k)[:, None, None], _PANDA_GENERATORS[name](u[:, :38]), body)
    yaw = _lerp(u[:, 39], -yaw_range, yaw_range)
    return BoxScenes(yaw, torch.cat([floor, body], 1))


def piano_body_spheres() -> torch.Tensor:
    """The piano-like body as spheres (13, 4) (x, y, z, r) in its frame: a 0.9 x 0.4 x 0.5 m
    case (10 spheres) on three legs."""
    case = [[x, y, 0.05, 0.17] for x in (-0.33, -0.11, 0.11, 0.33) for y in (-0.05, 0.05)]
    case += [[-0.22, 0.0, 0.2, 0.1], [0.22, 0.0, 0.2, 0.1]]
    legs = [[-0.36, -0.1, -0.25, 0.05], [0.36, -0.1, -0.25, 0.05], [0.0, 0.12, -0.25, 0.05]]
    return torch.tensor(case + legs, dtype=torch.float64)


def random_piano_rooms(u: torch.Tensor) -> BoxScenes:
    """Two rooms split by a wall at x = 0 with one doorway, from uniforms u (n, 14): door
    position, width (0.8-1.2 m) and height (0.9-1.3 m), and one piece of furniture per room.

    Returns :class:`BoxScenes` (yaw 0) with 12 boxes per scene: floor, ceiling, four outer walls,
    three wall pieces around the door, two pieces of furniture, one unused slot.
    """
    n = u.shape[0]
    hx, hy = _ROOM_HALF
    top = _ROOM_HEIGHT
    door_y, door_half = _lerp(u[:, 0], -0.6, 0.6), _lerp(u[:, 1], 0.4, 0.6)
    door_top = _lerp(u[:, 2], 0.9, 1.3)
    w = 0.05
    z = u.new_zeros(n)
    boxes = [
        _box(z, 0.0, -w, hx + w, hy + w, w),
        _box(z, 0.0, top + w, hx + w, hy + w, w),
        _box(z + hx + w, 0.0, top / 2, w, hy, top / 2),
        _box(z - hx - w, 0.0, top / 2, w, hy, top / 2),
        _box(z, hy + w, top / 2, hx, w, top / 2),
        _box(z, -hy - w, top / 2, hx, w, top / 2),
    ]
    low_edge, high_edge = door_y - door_half, door_y + door_half
    boxes.append(_box(z, (low_edge - hy) / 2, top / 2, w, (low_edge + hy) / 2, top / 2))
    boxes.append(_box(z, (high_edge + hy) / 2, top / 2, w, (hy - high_edge) / 2, top / 2))
    boxes.append(_box(z, door_y, (door_top + top) / 2, w, door_half, (top - door_top) / 2))
    for side, col in ((-1.0, 3), (1.0, 8)):  # one piece of furniture against a side wall
        fx, fy = _lerp(u[:, col], 0.1, 0.3), _lerp(u[:, col + 1], 0.1, 0.3)
        fz = _lerp(u[:, col + 2], 0.15, 0.4)
        cx = side * _lerp(u[:, col + 3], 0.9, hx - 0.35)
        cy = torch.where(u[:, col + 4] < 0.5, -hy + fy, hy - fy)
        boxes.append(_box(cx, cy, fz, fx, fy, fz))
    boxes.append(_inert(n, u))
    return BoxScenes(u.new_zeros(n), torch.stack(boxes, 1))


def random_discs(
    u: torch.Tensor, count: int, radius: tuple[float, float], bounds: torch.Tensor
) -> DiscScenes:
    """``count`` discs per scene with radii in ``radius`` and centres uniform in ``bounds``
    (2, 2) [[x_min, y_min], [x_max, y_max]], from uniforms u (n, 3 * count)."""
    n = u.shape[0]
    v = u[:, : 3 * count].reshape(n, count, 3)
    lo, hi = bounds[0], bounds[1]
    centre = lo + v[..., :2] * (hi - lo)
    r = _lerp(v[..., 2], radius[0], radius[1])
    return DiscScenes(torch.cat([centre, r.unsqueeze(-1)], -1))


def load_discs(obstacles) -> np.ndarray:
    """Discs (K, 3) as (x, y, r) from an array-like, or from an OMPL ``circle_obstacles.txt``
    file read by :func:`torchplan.scenes.read_disc_obstacles`."""
    if isinstance(obstacles, (str, Path)):
        from torchplan.scenes import read_disc_obstacles

        discs = read_disc_obstacles(obstacles)
    else:
        try:
            discs = np.asarray(
                obstacles.detach().cpu() if isinstance(obstacles, torch.Tensor) else obstacles,
                dtype=np.float64,
            )
        except (TypeError, ValueError):
            raise InputError(
                f"Maze2D(obstacles): expected a file or (K, 3) discs (x, y, r), got "
                f"{describe(obstacles)}"
            ) from None
        if discs.ndim != 2 or discs.shape[1] != 3:
            raise InputError(
                f"Maze2D(obstacles): expected (K, 3) discs (x, y, r), got shape {discs.shape}"
            )
    if not np.isfinite(discs).all() or (discs[:, 2] < 0).any():
        raise InputError("Maze2D(obstacles): discs must be finite with radii >= 0")
    return discs
