"""The paper's two rigid-body problems, built in code: the piano mover's problem and the
helicopter.

Both move a free-flying body (``tp.Robot.free_flyer``, ``q = (x, y, z, yaw, pitch, roll)``)
through a world of boxes. The bodies are unions of boxes and cylinders (see ``_bodies``), covered
by spheres that contain them; the worlds are exact boxes (``World(cuboids=...)``). Everything is
a pure function of the arguments, so the problems are the same on every machine.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike

from torchplan.scenes._bodies import Part, body_mesh, body_spheres, box_part, cylinder_part
from torchplan.scenes._problem import Problem

__all__ = ["APARTMENT_DOOR_WIDTH", "helicopter", "helicopter_parts", "piano", "piano_parts"]

_HALF_PI = math.pi / 2

# --- the piano --------------------------------------------------------------------------------

APARTMENT_SIZE = (12.0, 6.0, 2.7)  # m: length (x), depth (y), height (z)
APARTMENT_DOOR_WIDTH = 1.4  # m: narrower than the piano is long, wider than it is deep
APARTMENT_DOOR_HEIGHT = 2.1  # m
_WALL = 0.2  # m, wall thickness


def piano_parts() -> list[Part]:
    """A grand-piano-like body: case, keyboard, propped lid, three legs (body frame, metres).

    The body frame sits at the centre of its bounding box, x along the keyboard (1.6 m long),
    y from the keyboard (-) to the lid's hinge (+), z up.
    """
    lid_angle = 0.35  # rad, how far the lid is propped open
    parts = [
        box_part([1.6, 0.7, 0.35], [0.0, 0.0, 0.175], tolerance=0.13),  # case
        box_part([1.2, 0.22, 0.08], [0.0, -0.46, 0.2], tolerance=0.1),  # keyboard
        box_part(
            [1.5, 0.6, 0.03],
            [0.0, 0.35 - 0.3 * math.cos(lid_angle), 0.365 + 0.3 * math.sin(lid_angle)],
            rpy=(-lid_angle, 0.0, 0.0),
            tolerance=0.15,
        ),  # lid, hinged at the back edge of the case
    ]
    for x, y in ((0.68, 0.24), (-0.68, 0.24), (0.0, -0.24)):
        parts.append(box_part([0.09, 0.09, 0.55], [x, y, -0.275], tolerance=0.08))  # legs
    return _centred(parts)


def _centred(parts: list[Part]) -> list[Part]:
    """The parts moved so that the body frame is the centre of their bounding box."""
    lo, hi = body_mesh(parts).bounds
    shift = np.eye(4)
    shift[:3, 3] = -(lo + hi) / 2
    return [Part(p.kind, p.size, shift @ p.pose, p.tolerance) for p in parts]


def _box(lo: ArrayLike, hi: ArrayLike) -> list[float]:
    """A World cuboid row (x, y, z, qx, qy, qz, qw, sx, sy, sz) from its min and max corners."""
    low, high = np.asarray(lo, float), np.asarray(hi, float)
    return [*((low + high) / 2), 0.0, 0.0, 0.0, 1.0, *(high - low)]


def apartment_boxes() -> np.ndarray:
    """(K, 10) cuboids of the apartment: floor, ceiling, outer walls, two inner walls with a door
    each (at opposite sides, so the piano must cross room B), and furniture."""
    lx, ly, lz = APARTMENT_SIZE
    t = _WALL
    w, h = APARTMENT_DOOR_WIDTH, APARTMENT_DOOR_HEIGHT
    rows = [
        _box([-t, -t, -t], [lx + t, ly + t, 0.0]),  # floor
        _box([-t, -t, lz], [lx + t, ly + t, lz + t]),  # ceiling
        _box([-t, -t, 0.0], [0.0, ly + t, lz]),  # west wall
        _box([lx, -t, 0.0], [lx + t, ly + t, lz]),  # east wall
        _box([0.0, -t, 0.0], [lx, 0.0, lz]),  # south wall
        _box([0.0, ly, 0.0], [lx, ly + t, lz]),  # north wall
    ]
    for x, door_y in ((4.0, 1.4), (8.0, 4.6)):
        lo_y, hi_y = door_y - w / 2, door_y + w / 2
        rows.append(_box([x - t / 2, 0.0, 0.0], [x + t / 2, lo_y, lz]))
        rows.append(_box([x - t / 2, hi_y, 0.0], [x + t / 2, ly, lz]))
        rows.append(_box([x - t / 2, lo_y, h], [x + t / 2, hi_y, lz]))  # lintel
    furniture = [
        ([0.9, 0.9, 0.0], [2.1, 1.7, 0.75]),  # room A: table
        ([0.0, 5.2, 0.0], [1.2, 6.0, 2.0]),  # room A: wardrobe in the corner
        ([5.0, 0.0, 0.0], [7.0, 0.9, 0.8]),  # room B: sofa along the south wall
        ([5.8, 2.8, 0.0], [6.2, 3.2, lz]),  # room B: a pillar in the middle
        ([6.8, 5.5, 0.0], [8.0 - t / 2, 6.0, 1.8]),  # room B: shelf by the second door
        ([10.0, 4.2, 0.0], [12.0, 6.0, 0.5]),  # room C: bed
        ([8.1, 0.0, 0.0], [8.7, 2.0, 1.9]),  # room C: cupboard beside the wall
    ]
    rows += [_box(lo, hi) for lo, hi in furniture]
    return np.asarray(rows)


def piano(*, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> Problem:
    """The piano mover's problem: carry a grand piano from room A to room C of an apartment.

    Three rooms in a row (12 x 6 x 2.7 m) are joined by 1.4 m doors at opposite ends of the two
    inner walls; the piano (1.6 m long, its sphere model about 1.8 m) stands side-on to the
    walls at the start and at the goal, so it must turn to pass each door, and cross room B
    between a sofa, a pillar and a shelf. Start and goal: the piano upright on its legs.
    """
    parts = piano_parts()
    lx, ly, lz = APARTMENT_SIZE
    bounds = [[0.3, 0.3, 0.3], [lx - 0.3, ly - 0.3, lz - 0.3]]
    start = [2.2, 3.6, 0.75, _HALF_PI, 0.0, 0.0]
    goal = [10.2, 2.2, 0.75, _HALF_PI, 0.0, 0.0]
    return _free_flyer_problem(
        "piano",
        parts,
        apartment_boxes(),
        bounds,
        start,
        goal,
        "the piano mover's problem: a grand piano through two doors of an apartment",
        dtype,
        device,
    )


# --- the helicopter ---------------------------------------------------------------------------

HELI_SPACE = (20.0, 14.0, 8.0)  # m
_HELI_SEED = 2010


def helicopter_parts() -> list[Part]:
    """A helicopter-like body: fuselage, tail boom and fin, mast, rotor disc, tail rotor, skids.

    Body frame: x forward, z up, the origin at the centre of the bounding box; the main rotor
    disc is 2.6 m across.
    """
    along_x = (0.0, _HALF_PI, 0.0)  # a cylinder's z axis turned onto x
    parts = [
        cylinder_part(1.8, 0.4, [0.0, 0.0, 0.0], rpy=along_x, tolerance=0.1),  # fuselage
        cylinder_part(1.6, 0.08, [-1.7, 0.0, 0.1], rpy=along_x, tolerance=0.08),  # tail boom
        box_part([0.3, 0.04, 0.5], [-2.45, 0.0, 0.3], tolerance=0.08),  # tail fin
        cylinder_part(0.04, 0.3, [-2.45, 0.12, 0.3], rpy=(_HALF_PI, 0.0, 0.0), tolerance=0.12),
        cylinder_part(0.3, 0.05, [0.0, 0.0, 0.55], tolerance=0.05),  # mast
        cylinder_part(0.04, 1.3, [0.0, 0.0, 0.72], tolerance=0.25),  # main rotor disc
        box_part([1.6, 0.06, 0.06], [0.0, 0.35, -0.6], tolerance=0.08),  # skids
        box_part([1.6, 0.06, 0.06], [0.0, -0.35, -0.6], tolerance=0.08),
    ]
    return _centred(parts)


def city_boxes(seed: int = _HELI_SEED) -> np.ndarray:
    """(K, 10) cuboids of the helicopter's world: ground, a wall with three windows across the
    middle, and buildings and floating blocks placed from ``seed`` away from start and goal."""
    lx, ly, lz = HELI_SPACE
    rows = [_box([-1.0, -1.0, -0.5], [lx + 1.0, ly + 1.0, 0.0])]  # ground
    # the wall at x = 10, 0.4 m thick, with three 3.0 x 3.0 m windows
    x0, x1 = 9.8, 10.2
    windows = [(2.0, 5.0, 1.2, 4.2), (6.0, 9.0, 4.2, 7.2), (10.6, 13.6, 2.0, 5.0)]
    edges_y = [0.0, *sorted(v for w in windows for v in w[:2]), ly]
    for y0, y1 in zip(edges_y[0::2], edges_y[1::2]):
        rows.append(_box([x0, y0, 0.0], [x1, y1, lz]))  # solid strips between windows
    for y0, y1, z0, z1 in windows:
        rows.append(_box([x0, y0, 0.0], [x1, y1, z0]))  # below the window
        rows.append(_box([x0, y0, z1], [x1, y1, lz]))  # above it
    rng = np.random.default_rng(seed)
    start, goal = np.array([2.0, 2.0, 2.0]), np.array([18.0, 12.0, 5.0])
    placed = 0
    while placed < 28:
        size = rng.uniform([0.6, 0.6, 1.0], [2.2, 2.2, 6.5])
        centre = rng.uniform([0.0, 0.0], [lx, ly])
        floating = rng.random() < 0.35
        if floating:
            size[2] = rng.uniform(0.6, 1.6)
            z0 = rng.uniform(1.5, lz - size[2])
        else:
            z0 = 0.0
        lo = np.array([*(centre - size[:2] / 2), z0])
        hi = lo + size
        near = [np.linalg.norm(np.clip(p, lo, hi) - p) < 3.0 for p in (start, goal)]
        if any(near) or (lo[0] < x1 + 1.5 and hi[0] > x0 - 1.5):
            continue  # keep start, goal and the wall's approaches open
        rows.append(_box(lo, hi))
        placed += 1
    return np.asarray(rows)


def helicopter(
    *,
    seed: int = _HELI_SEED,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Problem:
    """The helicopter problem: fly across a cluttered 20 x 14 x 8 m space through a wall.

    The 2.6 m rotor disc (about 3.1 m with its spheres) is wider than the wall's 3.0 x 3.0 m
    windows, so the helicopter must bank or pitch to pass one; buildings and floating blocks
    (placed from ``seed``) clutter both sides.
    """
    parts = helicopter_parts()
    lx, ly, lz = HELI_SPACE
    bounds = [[1.0, 1.0, 1.0], [lx - 1.0, ly - 1.0, lz - 1.0]]
    start = [2.0, 2.0, 2.0, 0.0, 0.0, 0.0]
    goal = [18.0, 12.0, 5.0, _HALF_PI, 0.0, 0.0]
    return _free_flyer_problem(
        "helicopter",
        parts,
        city_boxes(seed),
        bounds,
        start,
        goal,
        "the helicopter problem: fly through a window of a wall in a cluttered space",
        dtype,
        device,
        extra={"seed": seed},
    )


# --- shared -------------------------------------------------------------------------------------


def _free_flyer_problem(
    name: str,
    parts: list[Part],
    boxes: Any,
    bounds: Any,
    start: Sequence[float],
    goal: Sequence[float],
    description: str,
    dtype: torch.dtype | None,
    device: torch.device | str | None,
    extra: dict[str, Any] | None = None,
) -> Problem:
    from torchplan.robot import Robot
    from torchplan.world import World

    dtype = dtype or torch.get_default_dtype()
    device = torch.device(device) if device is not None else torch.device("cpu")
    spheres = body_spheres(parts)
    robot = Robot.free_flyer(spheres, bounds, name=name).to(device=device, dtype=dtype)
    world = World(cuboids=boxes, dtype=dtype, device=device)
    return Problem(
        name=name,
        start=torch.tensor(start, dtype=dtype, device=device),
        goal=torch.tensor(goal, dtype=dtype, device=device),
        robot=robot,
        world=world,
        description=description,
        info={"body_mesh": body_mesh(parts), "parts": parts, **(extra or {})},
    )
