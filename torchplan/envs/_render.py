"""``render_mode="rgb_array"`` frames: obstacles, robot spheres, goal and planned path.

The disc maze is drawn from above. The 3-D tasks are drawn in an orthographic view with the
painter's algorithm (far things first): box faces turned towards the camera, shaded by a fixed
light, and the robot's spheres as discs of their true projected size. The goal configuration's
spheres are drawn faint green, the planned path as the trace of the robot's hand (Panda) or of
the body's origin (piano). Matplotlib's Agg canvas draws off-screen; no window opens.
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = ["render_frame"]

_SIZE = (480, 480)
_DPI = 96
_BOX_COLOUR = np.array([0.72, 0.58, 0.42])
_LIGHT = np.array([0.4, -0.3, 0.87])
# face directions of a box (local frame) and their corner indices
_FACES = [
    (np.array([1, 0, 0]), [1, 3, 7, 5]),
    (np.array([-1, 0, 0]), [0, 4, 6, 2]),
    (np.array([0, 1, 0]), [2, 6, 7, 3]),
    (np.array([0, -1, 0]), [0, 1, 5, 4]),
    (np.array([0, 0, 1]), [4, 5, 7, 6]),
    (np.array([0, 0, -1]), [0, 2, 3, 1]),
]
_CORNERS = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], float)


def _figure():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(_SIZE[0] / _DPI, _SIZE[1] / _DPI), dpi=_DPI)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ax.set_aspect("equal")
    return fig, canvas, ax


def _pixels(fig, canvas) -> np.ndarray:
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3])


def render_frame(core, index: int) -> np.ndarray:
    """An (H, W, 3) uint8 frame of environment ``index`` of a core."""
    if core.task.name == "maze2d":
        return _maze(core, index)
    return _scene3d(core, index)


def _path_states(core, index: int) -> np.ndarray | None:
    if not bool(core.planned[index]):
        return None
    n = int(core.path_len[index])
    return core.path[index, :n].detach().cpu().numpy() if n > 1 else None


def _maze(core, i: int) -> np.ndarray:
    from matplotlib.patches import Circle, Rectangle

    task = core.task
    fig, canvas, ax = _figure()
    lo, hi = task.lower.cpu().numpy(), task.upper.cpu().numpy()
    ax.add_patch(Rectangle(lo, *(hi - lo), facecolor="#f7f7f2", edgecolor="#333333", lw=2))
    for x, y, r in core.scenes.discs[i].cpu().numpy():
        if r > 0:
            ax.add_patch(Circle((x, y), r, facecolor="#7a7a7a", edgecolor="#444444"))
    path = _path_states(core, i)
    if path is not None:
        ax.plot(path[:, 0], path[:, 1], color="#e08a00", lw=2, zorder=3)
    gx, gy = core.goal[i].cpu().numpy()
    rr = task.robot_radius
    ax.add_patch(
        Circle(
            (gx, gy),
            max(rr, task.goal_tolerance),
            facecolor="none",
            edgecolor="#1a9641",
            lw=2.5,
            zorder=4,
        )
    )
    x, y = core.q[i].cpu().numpy()
    ax.add_patch(Circle((x, y), rr, facecolor="#2b6cb0", edgecolor="black", zorder=5))
    pad = 0.02 * float((hi - lo).max())
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    return _pixels(fig, canvas)


class _Camera:
    def __init__(self, azimuth: float, elevation: float, target: np.ndarray):
        ca, sa, ce, se = (
            math.cos(azimuth),
            math.sin(azimuth),
            math.cos(elevation),
            math.sin(elevation),
        )
        self.toward = np.array([ce * ca, ce * sa, se])  # from the scene towards the camera
        self.right = np.array([-sa, ca, 0.0])
        self.up = np.cross(self.toward, self.right)
        self.target = target

    def project(self, p: np.ndarray) -> np.ndarray:
        d = p - self.target
        return np.stack([d @ self.right, d @ self.up], -1)

    def depth(self, p: np.ndarray) -> np.ndarray:
        return (p - self.target) @ self.toward


def _box_items(cam: _Camera, yaw: float, box: np.ndarray, alpha: float):
    """(depth, kind, data) draw items of one box: its faces turned to the camera."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    centre, half = box[:3], box[3:6]
    corners = (centre + _CORNERS * half) @ rot.T
    items = []
    for normal, idx in _FACES:
        n = rot @ normal
        if n @ cam.toward <= 0:
            continue
        shade = 0.55 + 0.45 * max(0.0, float(n @ _LIGHT))
        face = corners[idx]
        colour = np.clip(_BOX_COLOUR * shade, 0, 1)
        items.append((float(cam.depth(face.mean(0))), "face", (cam.project(face), colour, alpha)))
    return items


def _scene3d(core, i: int) -> np.ndarray:
    from matplotlib.patches import Circle, Polygon

    task = core.task
    robot = task.robot
    piano = task.name == "piano_mover"
    q = core.q[i : i + 1]
    goal = core.goal[i : i + 1]
    with torch.no_grad():
        spheres = robot.spheres(q)[0].cpu().numpy()
        goal_spheres = robot.spheres(goal)[0].cpu().numpy()
    yaw = float(core.scenes.yaw[i])
    boxes = core.scenes.boxes[i].cpu().numpy()
    if piano:
        cam = _Camera(math.radians(-60), math.radians(55), np.array([0.0, 0.0, 0.5]))
        drawn = [0, 6, 7, 8, 9, 10]  # floor, the door's wall, furniture (not ceiling, outer walls)
        span = 3.0
    else:
        # from behind the robot's shoulder, looking into the open side of the scene
        target = np.array([0.2 * math.cos(yaw), 0.2 * math.sin(yaw), 0.3])
        cam = _Camera(yaw + math.radians(140), math.radians(28), target)
        drawn = list(range(1, boxes.shape[0]))  # the floor is left out: it fills the view
        span = 1.15
    items = []
    for k in drawn:
        if boxes[k, 3:6].max() > 0 and abs(boxes[k, 0]) < 1e3:
            items += _box_items(cam, yaw, boxes[k], 1.0 if k else 0.35)
    links = robot.sphere_links.cpu().numpy()
    palette = np.array([[0.85, 0.85, 0.88], [0.2, 0.42, 0.69]])
    for s, link in zip(spheres, links):
        colour = palette[1] if piano or link % 2 else palette[0]
        items.append((float(cam.depth(s[:3])), "sphere", (cam.project(s[:3]), s[3], colour, 1.0)))
    for s in goal_spheres:
        items.append(
            (
                float(cam.depth(s[:3])),
                "sphere",
                (cam.project(s[:3]), s[3], np.array([0.1, 0.6, 0.25]), 0.22),
            )
        )
    fig, canvas, ax = _figure()
    ax.set_facecolor("#f4f4f0")
    fig.set_facecolor("#f4f4f0")
    for z, (_, kind, data) in enumerate(sorted(items, key=lambda item: item[0])):
        if kind == "face":
            poly, colour, alpha = data
            ax.add_patch(
                Polygon(
                    poly,
                    closed=True,
                    facecolor=colour,
                    edgecolor="#5a4630",
                    lw=0.6,
                    alpha=alpha,
                    zorder=z,
                )
            )
        else:
            centre, r, colour, alpha = data
            ax.add_patch(
                Circle(
                    centre,
                    r,
                    facecolor=colour,
                    edgecolor="#333333",
                    lw=0.4 if alpha == 1.0 else 0.0,
                    alpha=alpha,
                    zorder=z,
                )
            )
    path = _path_states(core, i)
    if path is not None:
        with torch.no_grad():
            states = torch.as_tensor(path, device=core.device)
            if piano:
                trace = path[:, :3]
            else:  # the hand: the mean of the spheres of the last links
                s = robot.spheres(states).cpu().numpy()
                trace = s[:, links >= links.max() - 2, :3].mean(1)
        xy = cam.project(trace)
        ax.plot(xy[:, 0], xy[:, 1], color="#e08a00", lw=2.2, zorder=len(items) + 1)
        ax.plot(*xy[-1], marker="*", ms=14, color="#1a9641", zorder=len(items) + 2)
    ax.set_xlim(-span, span)
    ax.set_ylim(-span, span)
    return _pixels(fig, canvas)
