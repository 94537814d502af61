"""The 2-D disc world: a disc robot (or a point) among circular obstacles in the plane.

Files in OMPL's format (``circle_obstacles.txt``: a ``units:`` line, a header, then one
``id x y r`` row per disc; ``circle_queries.txt``: ``i start: x y`` and ``i goal: x y`` rows) are
read by :func:`disc_world`; :func:`random_disc_world` makes a world of the same kind from a seed,
so nothing outside the package is needed. The planning space is the obstacles' bounding box.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from torchplan._optional import require
from torchplan.errors import InputError, check_tensor, describe
from torchplan.scenes._problem import Problem, ProblemError

__all__ = [
    "DiscValidity",
    "disc_world",
    "random_disc_world",
    "read_disc_obstacles",
    "read_disc_queries",
]


class DiscValidity:
    """Validity of a disc robot of ``robot_radius`` among discs: ``q (..., 2) -> (...,) bool``.

    A position is valid when its distance to every disc centre exceeds that disc's radius plus
    ``robot_radius`` (exact; a point robot for radius 0). ``discs``: (K, 3) as (x, y, r).
    """

    def __init__(self, discs: torch.Tensor, robot_radius: float = 0.0) -> None:
        self.discs = check_tensor(discs, "DiscValidity(discs)", shape=("K", 3), floating=True)
        if not (math.isfinite(robot_radius) and robot_radius >= 0):
            raise InputError(f"DiscValidity(robot_radius): expected >= 0, got {robot_radius}")
        self.robot_radius = float(robot_radius)
        self._chunk = 1 << 16

    def clearance(self, q: torch.Tensor) -> torch.Tensor:
        """(...,) distance from the robot's boundary to the nearest disc (negative inside)."""
        q = check_tensor(q, "DiscValidity(q)", floating=True)
        if q.shape[-1] != 2:
            raise InputError(f"DiscValidity(q): expected (..., 2), got {describe(q)}")
        flat = q.reshape(-1, 2)
        discs = self.discs.to(flat)
        out = []
        for s in range(0, flat.shape[0], self._chunk):
            part = flat[s : s + self._chunk]
            d = torch.cdist(part, discs[:, :2]) - discs[:, 2]
            out.append(d.amin(1) if discs.shape[0] else torch.full_like(part[:, 0], math.inf))
        dist = torch.cat(out) if out else flat[:, 0]
        return (dist - self.robot_radius).reshape(q.shape[:-1])

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        return self.clearance(q) > 0

    def inflated(self, margin: float) -> DiscValidity:
        """The same discs with ``margin`` (m) more clearance required."""
        return DiscValidity(self.discs, self.robot_radius + float(margin))

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> DiscValidity:
        return DiscValidity(self.discs.to(device=device, dtype=dtype), self.robot_radius)


def _rows(path: str | Path, what: str) -> list[list[str]]:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ProblemError(f"{what}: cannot read {str(path)!r}: {exc.strerror or exc}") from exc
    return [line.split() for line in text.splitlines() if line.strip()]


def read_disc_obstacles(path: str | Path) -> np.ndarray:
    """(K, 3) discs (x, y, r) from an OMPL ``circle_obstacles.txt`` (metres)."""
    what = "read_disc_obstacles"
    rows = []
    for lineno, parts in enumerate(_rows(path, what), 1):
        if parts[0].rstrip(":").lower() == "units" or parts == ["x", "y", "r"]:
            continue
        try:
            values = [float(v) for v in parts]
        except ValueError:
            raise ProblemError(
                f"{what}: {path}, line {lineno}: expected 'id x y r' numbers, got "
                f"{' '.join(parts)!r}"
            ) from None
        if len(values) == 4:
            values = values[1:]
        if len(values) != 3 or not all(map(math.isfinite, values)) or values[2] <= 0:
            raise ProblemError(
                f"{what}: {path}, line {lineno}: expected 'id x y r' with r > 0, got "
                f"{' '.join(parts)!r}"
            )
        rows.append(values)
    if not rows:
        raise ProblemError(f"{what}: {path}: no discs found (expected 'id x y r' rows)")
    return np.asarray(rows, dtype=np.float64)


def read_disc_queries(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Starts (Q, 2) and goals (Q, 2) from an OMPL ``circle_queries.txt``, in query order."""
    what = "read_disc_queries"
    found: dict[int, dict[str, list[float]]] = {}
    for lineno, parts in enumerate(_rows(path, what), 1):
        try:
            index, label, x, y = (
                int(parts[0]),
                parts[1].rstrip(":"),
                float(parts[2]),
                float(parts[3]),
            )
            if len(parts) != 4 or label not in ("start", "goal"):
                raise ValueError
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError
        except (ValueError, IndexError):
            raise ProblemError(
                f"{what}: {path}, line {lineno}: expected 'i start: x y' or 'i goal: x y', got "
                f"{' '.join(parts)!r}"
            ) from None
        found.setdefault(index, {})[label] = [x, y]
    incomplete = [i for i, q in found.items() if len(q) != 2]
    if incomplete or not found:
        raise ProblemError(
            f"{what}: {path}: every query needs a start and a goal; "
            + (f"queries {incomplete[:5]} lack one" if incomplete else "no queries found")
        )
    order = sorted(found)
    starts = np.asarray([found[i]["start"] for i in order])
    goals = np.asarray([found[i]["goal"] for i in order])
    return starts, goals


def _disc_problem(
    name: str,
    discs: np.ndarray,
    starts: np.ndarray,
    goals: np.ndarray,
    robot_radius: float,
    bounds: np.ndarray,
    description: str,
    info: dict,
    dtype: torch.dtype | None,
    device: torch.device | str | None,
) -> Problem:
    from torchplan.planners import BoxSpace

    dtype = dtype or torch.get_default_dtype()
    discs_t = torch.as_tensor(discs, dtype=dtype, device=device)
    lower = torch.as_tensor(bounds[0], dtype=dtype, device=device)
    upper = torch.as_tensor(bounds[1], dtype=dtype, device=device)
    # 1/20 of the smallest disc radius: a straight step this long cannot skip a disc's chord
    resolution = float(max(discs[:, 2].min(), 1e-3)) / 20
    space = BoxSpace(lower, upper, resolution=resolution)
    return Problem(
        name=name,
        start=torch.as_tensor(starts, dtype=dtype, device=device),
        goal=torch.as_tensor(goals, dtype=dtype, device=device),
        space=space,
        validity=DiscValidity(discs_t, robot_radius),
        description=description,
        info={"discs": discs_t, "robot_radius": float(robot_radius), **info},
    )


def _world_bounds(discs: np.ndarray, margin: float) -> np.ndarray:
    lo = (discs[:, :2] - discs[:, 2:]).min(0) - margin
    hi = (discs[:, :2] + discs[:, 2:]).max(0) + margin
    return np.stack([lo, hi])


def disc_world(
    obstacles_path: str | Path,
    queries_path: str | Path | None = None,
    *,
    robot_radius: float = 0.0,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Problem:
    """The 2-D disc world of an OMPL obstacle file, with the queries of a query file.

    Args:
        obstacles_path: ``circle_obstacles.txt`` (``id x y r`` rows, metres).
        queries_path: ``circle_queries.txt``; None = ``circle_queries.txt`` beside the
            obstacles if present, else one query across the world's diagonal.
        robot_radius: radius of the disc robot (m, >= 0; 0 is OMPL's point robot).

    Returns:
        a :class:`Problem` with ``space`` (a ``BoxSpace`` over the discs' bounding box),
        ``validity`` (a :class:`DiscValidity`), ``start``/``goal`` (Q, 2) for Q queries, and
        ``info["discs"]`` (K, 3). Queries whose start or goal is invalid for this radius are kept;
        the planner reports them as such.
    """
    if not (isinstance(robot_radius, (int, float)) and math.isfinite(robot_radius)):
        raise InputError(f"disc_world(robot_radius): expected a number >= 0, got {robot_radius!r}")
    if robot_radius < 0:
        raise InputError(f"disc_world(robot_radius): expected >= 0, got {robot_radius}")
    obstacles_path = Path(obstacles_path)
    discs = read_disc_obstacles(obstacles_path)
    bounds = _world_bounds(discs, 0.0)
    if queries_path is None and (obstacles_path.parent / "circle_queries.txt").is_file():
        queries_path = obstacles_path.parent / "circle_queries.txt"
    if queries_path is not None:
        starts, goals = read_disc_queries(queries_path)
    else:
        starts, goals = (
            bounds[:1] + 0.02 * (bounds[1:] - bounds[:1]),
            bounds[1:] - 0.02 * (bounds[1:] - bounds[:1]),
        )
    outside = ~((starts >= bounds[0]) & (starts <= bounds[1])).all(1) | ~(
        (goals >= bounds[0]) & (goals <= bounds[1])
    ).all(1)
    if outside.any():
        bounds = np.stack(
            [
                np.minimum(bounds[0], np.minimum(starts, goals).min(0)),
                np.maximum(bounds[1], np.maximum(starts, goals).max(0)),
            ]
        )
    return _disc_problem(
        "disc2d_ompl",
        discs,
        starts,
        goals,
        robot_radius,
        bounds,
        f"OMPL's 2-D disc world: {len(discs)} discs, {len(starts)} queries",
        {"obstacles_path": str(obstacles_path), "queries_path": str(queries_path or "")},
        dtype,
        device,
    )


def _largest_free_component(
    discs: np.ndarray, bounds: np.ndarray, radius: float, cell: float
) -> tuple[np.ndarray, np.ndarray]:
    """Free cells of a grid over the world and the label of the largest connected region."""
    ndimage = require("scipy.ndimage", "mesh", what="random_disc_world")

    nx = math.ceil((bounds[1, 0] - bounds[0, 0]) / cell)
    ny = math.ceil((bounds[1, 1] - bounds[0, 1]) / cell)
    xs = bounds[0, 0] + (np.arange(nx) + 0.5) * cell
    ys = bounds[0, 1] + (np.arange(ny) + 0.5) * cell
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    centres = np.stack([gx.ravel(), gy.ravel()], 1)
    d = np.linalg.norm(centres[:, None] - discs[None, :, :2], axis=-1) - discs[None, :, 2]
    # a cell counts as free only if the whole cell is (its half-diagonal of slack)
    free = (d.min(1) > radius + cell * math.sqrt(0.5)).reshape(nx, ny)
    labels, count = ndimage.label(free)
    if count == 0:
        return centres, np.zeros(nx * ny, dtype=bool)
    sizes = ndimage.sum(free, labels, index=np.arange(1, count + 1))
    best = int(np.argmax(sizes)) + 1
    return centres, (labels == best).ravel()


def random_disc_world(
    num_discs: int = 60,
    *,
    size: float = 64.0,
    radius_range: tuple[float, float] = (1.0, 5.0),
    num_queries: int = 16,
    robot_radius: float = 0.0,
    seed: int = 0,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Problem:
    """A disc world like OMPL's, generated from ``seed`` (deterministic, no files needed).

    ``num_discs`` discs with radii uniform in ``radius_range`` (m) in a ``size`` x ``size``
    square; ``num_queries`` start/goal pairs drawn from the largest connected free region (found
    on a grid flood fill), so every query is solvable, each pair at least half the square apart.
    """
    from torchplan.errors import check_positive_int

    check_positive_int(num_discs, "random_disc_world(num_discs)")
    check_positive_int(num_queries, "random_disc_world(num_queries)")
    lo_r, hi_r = (float(v) for v in radius_range)
    if not (0 < lo_r <= hi_r) or not (isinstance(size, (int, float)) and size > 4 * hi_r):
        raise InputError(
            "random_disc_world: expected 0 < radius_range[0] <= radius_range[1] < size / 4, got "
            f"radius_range={radius_range}, size={size}"
        )
    if not (math.isfinite(robot_radius) and robot_radius >= 0):
        raise InputError(f"random_disc_world(robot_radius): expected >= 0, got {robot_radius}")
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.0, size, size=(num_discs, 2))
    radii = rng.uniform(lo_r, hi_r, size=num_discs)
    discs = np.concatenate([centres, radii[:, None]], 1)
    bounds = np.array([[0.0, 0.0], [size, size]])
    cell = size / 256
    points, free = _largest_free_component(discs, bounds, robot_radius, cell)
    candidates = points[free]
    if len(candidates) < 2:
        raise ProblemError(
            f"random_disc_world: seed {seed} left no free space; use fewer or smaller discs"
        )
    starts, goals = [], []
    for _ in range(num_queries):
        for _attempt in range(1000):
            a, b = candidates[rng.integers(len(candidates), size=2)]
            if np.linalg.norm(a - b) >= size / 2:
                break
        starts.append(a)
        goals.append(b)
    return _disc_problem(
        "disc2d",
        discs,
        np.asarray(starts),
        np.asarray(goals),
        robot_radius,
        bounds,
        f"a generated 2-D disc world: {num_discs} discs, {num_queries} queries (seed {seed})",
        {"seed": seed},
        dtype,
        device,
    )
