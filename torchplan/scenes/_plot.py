"""Pictures of planned paths: a 2-D plot for planar problems, a 3-D view for robots.

The 3-D view draws the world's boxes and cylinders (translucent; obstacles wholly above
everything the robot reaches, such as a ceiling, are left out so the view from above stays
open), and the robot at a few poses along the path: a free flyer as its body mesh, any other
robot as its collision spheres, plus the trace of the body origin or the last sphere.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from torchplan._optional import require
from torchplan._report import colormap, new_figure
from torchplan.errors import InputError, check_tensor
from torchplan.scenes._problem import Problem

if TYPE_CHECKING:  # matplotlib is optional
    from matplotlib.figure import Figure

__all__ = ["plot_path"]

# one path (L, dof), a (B, L, dof) batch, or a sequence of paths
PathsLike = torch.Tensor | Sequence[torch.Tensor]


def _as_paths(paths: PathsLike, dof: int) -> list[np.ndarray]:
    if isinstance(paths, torch.Tensor):
        paths = [paths] if paths.dim() == 2 else list(paths)
    out = []
    for i, p in enumerate(paths):
        p = check_tensor(p, f"plot_path(paths[{i}])", shape=("L", dof), floating=True)
        out.append(p.detach().cpu().double().numpy())
    return out


def plot_path(
    problem: Problem,
    paths: PathsLike,
    out: str | Path,
    *,
    title: str | None = None,
    poses: int = 7,
    dpi: int = 110,
) -> Path:
    """Draw ``paths`` of ``problem`` into the PNG ``out`` and return its path.

    Args:
        problem: the :class:`Problem` the paths solve.
        paths: one path (L, dof), a list of paths, or a (B, L, dof) tensor; an empty list draws
            the problem alone (start and goal).
        out: the PNG to write (folders are created).
        poses: robot poses drawn along each path in 3-D (>= 2; the first path only).
    """
    arrays = _as_paths(paths, problem.dof)
    if not isinstance(poses, int) or poses < 2:
        raise InputError(f"plot_path(poses): expected an int >= 2, got {poses!r}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if problem.dof == 2 and problem.robot is None:
        fig = _plot_2d(problem, arrays)
    elif problem.robot is not None:
        fig = _plot_3d(problem, arrays, poses)
    else:
        raise InputError(
            f"plot_path: can draw 2-D problems and robot problems, got {problem.dof} DOF "
            "without a robot"
        )
    fig.suptitle(title or problem.description or problem.name, fontsize=10)
    fig.savefig(out, dpi=dpi)
    return out


# --- 2-D ----------------------------------------------------------------------------------------


def _plot_2d(problem: Problem, paths: list[np.ndarray]) -> Figure:
    space = problem.config_space()
    lo = space.lower.detach().cpu().double().numpy()
    hi = space.upper.detach().cpu().double().numpy()
    fig = new_figure(figsize=(6.4, 6.4 * (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-9) + 0.4))
    ax = fig.subplots()
    discs = problem.info.get("discs")
    if discs is not None:
        Circle = require("matplotlib.patches", "viz", what="plot_path").Circle

        for x, y, r in discs.detach().cpu().double().numpy():
            ax.add_patch(Circle((x, y), r, color="0.45", lw=0))
    else:  # any 2-D validity: show it on a grid
        n = 300
        xs = np.linspace(lo[0], hi[0], n)
        ys = np.linspace(lo[1], hi[1], n)
        gx, gy = np.meshgrid(xs, ys)
        q = torch.as_tensor(np.stack([gx.ravel(), gy.ravel()], 1), dtype=space.dtype)
        free = problem.is_valid(q.to(space.device)).cpu().numpy().reshape(n, n)
        ax.imshow(
            ~free,
            origin="lower",
            extent=(lo[0], hi[0], lo[1], hi[1]),
            cmap="Greys",
            vmin=0,
            vmax=2.2,
        )
    colours = colormap("tab10")
    for i, p in enumerate(paths):
        ax.plot(p[:, 0], p[:, 1], "-", color=colours(i % 10), lw=1.6)
    starts = problem.start.reshape(-1, 2).detach().cpu().numpy()
    goals = problem.goal.reshape(-1, 2).detach().cpu().numpy()
    ax.plot(starts[:, 0], starts[:, 1], "o", color="tab:green", ms=5, label="start")
    ax.plot(goals[:, 0], goals[:, 1], "*", color="tab:red", ms=8, label="goal")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.tight_layout()
    return fig


# --- 3-D ----------------------------------------------------------------------------------------


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """(K, 4) quaternions (x, y, z, w) -> (K, 3, 3)."""
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


_CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
_CUBE_FACES = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]


def _box_polys(rows: np.ndarray) -> list[np.ndarray]:
    polys = []
    rot = _quat_matrix(rows[:, 3:7])
    for r, m in zip(rows, rot):
        corners = (_CUBE * (r[7:10] / 2)) @ m.T + r[:3]
        polys += [corners[f] for f in _CUBE_FACES]
    return polys


def _cylinder_polys(rows: np.ndarray, sections: int = 20) -> list[np.ndarray]:
    polys = []
    a = np.linspace(0, 2 * np.pi, sections + 1)
    rot = _quat_matrix(rows[:, 3:7])
    for r, m in zip(rows, rot):
        h, rad = r[7] / 2, r[8]
        ring = np.stack([rad * np.cos(a), rad * np.sin(a)], 1)
        top = np.concatenate([ring, np.full((len(a), 1), h)], 1) @ m.T + r[:3]
        bottom = np.concatenate([ring, np.full((len(a), 1), -h)], 1) @ m.T + r[:3]
        polys += [top, bottom]
        polys += [np.stack([bottom[i], bottom[i + 1], top[i + 1], top[i]]) for i in range(sections)]
    return polys


def _pose_indices(num: int, poses: int) -> np.ndarray:
    return np.unique(np.round(np.linspace(0, num - 1, min(poses, num))).astype(int))


def _plot_3d(problem: Problem, paths: list[np.ndarray], poses: int) -> Figure:
    art3d = require("mpl_toolkits.mplot3d.art3d", "viz", what="plot_path (3-D)")
    Poly3DCollection = art3d.Poly3DCollection

    from torchplan.planners import interpolate_path

    robot = problem.robot
    fig = new_figure(figsize=(8.0, 6.4))
    ax = fig.add_subplot(projection="3d")
    space = problem.config_space()
    dense_paths = []
    for p in paths:
        t = torch.as_tensor(p, dtype=space.dtype, device=space.device)
        if t.shape[0] > 1:
            d, n = interpolate_path(space, t[None], torch.tensor([t.shape[0]]), space.resolution)
            t = d[0, : int(n[0])]
        dense_paths.append(t)
    ends = [problem.start.reshape(-1, problem.dof)[:1], problem.goal.reshape(-1, problem.dof)[:1]]
    shown = [dense_paths[0]] if dense_paths else [torch.cat(ends)]
    with torch.no_grad():
        sph = [robot.spheres(q.to(robot.lower)).cpu().double().numpy() for q in shown]
        trace_sph = [robot.spheres(q.to(robot.lower)).cpu().double().numpy() for q in dense_paths]
    reach = np.concatenate([s.reshape(-1, 4) for s in sph])
    top = float((reach[:, 2] + reach[:, 3]).max())
    lo = (reach[:, :3] - reach[:, 3:]).min(0)
    hi = (reach[:, :3] + reach[:, 3:]).max(0)

    world = problem.world
    if world is not None:
        boxes = world.cuboids.reshape(-1, 10).detach().cpu().double().numpy()
        boxes = boxes[np.abs(boxes[:, 0]) < 1e3]  # stacked-world padding
        cyls = world.cylinders.reshape(-1, 9).detach().cpu().double().numpy()
        cyls = cyls[np.abs(cyls[:, 0]) < 1e3]
        polys = []
        if len(boxes):
            keep = boxes[:, 2] - np.abs(boxes[:, 7:10]).max(1) / 2 < top  # drop ceilings
            polys += _box_polys(boxes[keep])
        if len(cyls):
            polys += _cylinder_polys(cyls)
        if polys:
            allpts = np.concatenate(polys)
            lo = np.minimum(lo, np.percentile(allpts, 2, axis=0))
            hi = np.maximum(hi, np.percentile(allpts, 98, axis=0))
            ax.add_collection3d(
                Poly3DCollection(
                    polys, facecolor="0.6", edgecolor="0.35", linewidths=0.3, alpha=0.12
                )
            )

    cmap = colormap("viridis")
    states = shown[0].detach().cpu().double().numpy()
    idx = _pose_indices(len(states), poses)
    mesh = problem.info.get("body_mesh") if getattr(robot, "is_free_flyer", False) else None
    for j, i in enumerate(idx):
        colour = cmap(j / max(len(idx) - 1, 1))
        if mesh is not None:
            pose = robot.link_transforms(shown[0][i : i + 1].to(robot.lower))[0, -1]
            pose = pose.detach().cpu().double().numpy()
            verts = mesh.vertices @ pose[:3, :3].T + pose[:3, 3]
            ax.add_collection3d(
                Poly3DCollection(verts[mesh.faces], facecolor=colour, edgecolor="none", alpha=0.85)
            )
        else:
            ax.add_collection3d(
                Poly3DCollection(
                    _sphere_polys(sph[0][i]), facecolor=colour, edgecolor="none", alpha=0.55
                )
            )
    if mesh is None:  # the trace of the last sphere
        for s in trace_sph:
            trace = s[:, -1, :3]
            ax.plot(trace[:, 0], trace[:, 1], trace[:, 2], "-", color="tab:red", lw=1.2)
    else:  # the trace of the body origin
        for dense in dense_paths:
            pts = dense[:, :3].detach().cpu().numpy()
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], "-", color="tab:red", lw=1.2)
    span = np.maximum(hi - lo, 0.05 * (hi - lo).max())
    centre = (lo + hi) / 2
    ax.set_xlim(centre[0] - span[0] / 2, centre[0] + span[0] / 2)
    ax.set_ylim(centre[1] - span[1] / 2, centre[1] + span[1] / 2)
    ax.set_zlim(centre[2] - span[2] / 2, centre[2] + span[2] / 2)
    ax.set_box_aspect(tuple(span / span.max()))  # equal scale on every axis
    ax.view_init(elev=48, azim=-62)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    fig.tight_layout()
    return fig


_ICO = None


def _sphere_polys(spheres: np.ndarray) -> np.ndarray:
    """Low-poly triangles of each sphere (S, 4) -> (S * 20, 3, 3)."""
    global _ICO
    if _ICO is None:
        trimesh = require("trimesh", "mesh", what="plot_path (robot spheres)")
        ico = trimesh.creation.icosphere(subdivisions=1)
        _ICO = ico.vertices[ico.faces]  # (F, 3, 3) on the unit sphere
    tri = _ICO[None] * spheres[:, None, None, 3:4] + spheres[:, None, None, :3]
    return tri.reshape(-1, 3, 3)
