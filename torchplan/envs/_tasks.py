"""The three tasks: what a configuration is, how scenes, starts and goals are drawn, how clearance
and goal distance are measured. The environments (``_core``) run any of them the same way.

A task works on batches: ``clearance(q (M, dof), scenes, scene_index (M,) | None) -> (M,)``,
``start_candidates(u, scenes, index) -> (n, T, dof)`` and so on, all tensors on its device.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import ClassVar

import torch

from torchplan.envs import _scenes
from torchplan.envs._kernels import BoxScenes, DiscScenes, SphereRobotClearance, disc_clearance
from torchplan.errors import InputError

__all__ = ["Maze2DTask", "PandaReachTask", "PianoMoverTask", "Task"]


def wrap_angle(x: torch.Tensor) -> torch.Tensor:
    """Angles into [-pi, pi)."""
    return torch.remainder(x + math.pi, 2 * math.pi) - math.pi


@dataclass(frozen=True)
class Level:
    """A difficulty preset of a task: goal distance range (task metric), episode length."""

    goal_distance: tuple[float, float]
    max_steps: int


class Task:
    """Base of the tasks. Subclasses set the attributes below in ``__init__``.

    Attributes:
        name: short name ("panda_reach", ...).
        dof: configuration size.
        lower, upper: (dof,) bounds; continuous coordinates use [-pi, pi).
        continuous: (dof,) bool, wrap-around coordinates.
        step: (dof,) largest change per action unit: ``q' = q + action * step``.
        goal_tolerance: success when ``distance(q, goal) <= goal_tolerance``.
        cap: clearance clip in metres (the observation's clearance is in [-cap, cap]).
        max_steps: default episode length.
        goal_distance: (lo, hi) range of start-goal distances drawn.
        scene_uniforms: uniforms per scene draw.
        candidates: start / goal candidates per rejection round.
    """

    name: str
    dof: int
    lower: torch.Tensor
    upper: torch.Tensor
    continuous: torch.Tensor
    step: torch.Tensor
    goal_tolerance: float
    cap: float
    max_steps: int
    goal_distance: tuple[float, float]
    scene_uniforms: int
    candidates: int = 16
    fixed_scene: bool = False

    # --- geometry -----------------------------------------------------------------------
    def normalize(self, q: torch.Tensor) -> torch.Tensor:
        """Continuous coordinates wrapped, the others clamped into their bounds."""
        return torch.where(self.continuous, wrap_angle(q), q.clamp(self.lower, self.upper))

    def delta(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """``b - a`` the short way round for continuous coordinates."""
        d = b - a
        return torch.where(self.continuous, wrap_angle(d), d)

    def distance(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """The success metric between configurations (..., dof) -> (...,)."""
        return self.delta(a, b).norm(dim=-1)

    def within_limits(self, q: torch.Tensor) -> torch.Tensor:
        return ((q >= self.lower) & (q <= self.upper) | self.continuous).all(-1)

    # --- to be provided -------------------------------------------------------------------
    def make_scenes(self, u: torch.Tensor):
        raise NotImplementedError

    def clearance(self, q, scenes, scene_index):
        raise NotImplementedError

    def start_candidates(self, u: torch.Tensor, count: int) -> torch.Tensor:
        """(n, count, dof) candidate starts from uniforms u (n, count * dof)."""
        n = u.shape[0]
        v = u.view(n, count, self.dof)
        return self.lower + v * (self.upper - self.lower)

    def goal_candidates(self, u: torch.Tensor, start: torch.Tensor, count: int) -> torch.Tensor:
        """(n, count, dof) candidate goals at a distance in ``goal_distance`` from start (n, dof),
        from uniforms u (n, count * (dof + 1))."""
        n = u.shape[0]
        v = u.view(n, count, self.dof + 1)
        # a direction from a Gaussian by the Box-Muller transform of uniform pairs would need
        # more numbers; the cube's normalised points are spread well enough for this purpose
        direction = 2 * v[..., : self.dof] - 1
        direction = direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        lo, hi = self.goal_distance
        length = lo + (hi - lo) * v[..., self.dof :]
        return self.normalize(start.unsqueeze(1) + direction * length)

    def planning_space(self):
        raise NotImplementedError

    def scene_features(self, scenes) -> torch.Tensor:
        """(N, F) float32 numbers describing each scene, for ``scene_observation``."""
        raise NotImplementedError

    def scene_feature_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(F,) lower and upper bounds of :meth:`scene_features`."""
        raise NotImplementedError

    def to(self, device: torch.device) -> Task:
        raise NotImplementedError


def _level(levels: dict[int, Level], level: object, name: str) -> Level:
    if isinstance(level, bool) or not isinstance(level, int) or level not in levels:
        raise InputError(f"{name}(level): expected one of {sorted(levels)}, got {level!r}")
    return levels[level]


def _box_features(scenes: BoxScenes, slots: list[int]) -> torch.Tensor:
    """cos, sin of the scene yaw and the (centre, half extent) rows of ``slots``, unused
    (inert) slots as zeros: (N, 2 + 6 * len(slots))."""
    boxes = scenes.boxes[:, slots]
    used = (boxes[..., 3:6].amax(-1, keepdim=True) > 0) & (
        boxes[..., :3].abs().amax(-1, keepdim=True) < 100
    )
    boxes = torch.where(used, boxes, torch.zeros_like(boxes))
    yaw = torch.stack([torch.cos(scenes.yaw), torch.sin(scenes.yaw)], 1)
    return torch.cat([yaw, boxes.flatten(1)], 1)


@functools.lru_cache(maxsize=4)
def _panda(device: str):
    from torchplan.robot import Robot

    robot = Robot.builtin("panda")
    return robot if device == "cpu" else robot.to(device)


class PandaReachTask(Task):
    """The Panda's 7 joints; scenes from :func:`random_panda_scenes`; goal a configuration."""

    LEVELS: ClassVar[dict[int, Level]] = {
        0: Level((0.3, 0.8), 100),
        1: Level((0.8, 1.6), 150),
        2: Level((1.5, 3.0), 250),
    }

    def __init__(
        self,
        device: torch.device,
        level: int = 0,
        scene_types: tuple[str, ...] = _scenes.PANDA_SCENE_TYPES,
        yaw_range: float = math.pi,
        clearance_cap: float = 0.1,
        self_collision: bool = True,
        collision_mode: str = "auto",
    ) -> None:
        preset = _level(self.LEVELS, level, "PandaReach")
        scene_types = tuple(scene_types)
        unknown = [t for t in scene_types if t not in _scenes.PANDA_SCENE_TYPES]
        if not scene_types or unknown:
            raise InputError(
                f"PandaReach(scene_types): expected a non-empty subset of "
                f"{_scenes.PANDA_SCENE_TYPES}, got {scene_types!r}"
            )
        self.name = "panda_reach"
        self.robot = _panda(str(device))
        self.dof = self.robot.dof
        self.lower, self.upper = self.robot.lower, self.robot.upper
        self.continuous = self.robot.continuous
        self.step = torch.full((self.dof,), 0.05, device=device)
        self.goal_tolerance = 0.1
        self.cap = float(clearance_cap)
        self.max_steps = preset.max_steps
        self.goal_distance = preset.goal_distance
        self.scene_uniforms = _scenes.PANDA_UNIFORMS
        self.scene_types = scene_types
        self.yaw_range = float(yaw_range)
        self.kernel = SphereRobotClearance(
            self.robot, self.cap, self_collision=self_collision, mode=collision_mode
        )
        self._options = dict(
            level=level,
            scene_types=scene_types,
            yaw_range=yaw_range,
            clearance_cap=clearance_cap,
            self_collision=self_collision,
            collision_mode=collision_mode,
        )

    def make_scenes(self, u: torch.Tensor) -> BoxScenes:
        return _scenes.random_panda_scenes(u, self.scene_types, self.yaw_range)

    def clearance(self, q, scenes: BoxScenes, scene_index):
        return self.kernel(q, scenes, scene_index)

    def planning_space(self):
        from torchplan.planners import space_from_robot

        return space_from_robot(self.robot)

    def scene_features(self, scenes: BoxScenes) -> torch.Tensor:
        return _box_features(scenes, list(range(1, scenes.boxes.shape[1])))  # all but the floor

    def scene_feature_bounds(self):
        n = 2 + 6 * (_scenes.PANDA_NUM_BOXES - 1)
        return torch.full((n,), -2.0, device=self.step.device), torch.full(
            (n,), 2.0, device=self.step.device
        )

    def to(self, device: torch.device) -> PandaReachTask:
        return PandaReachTask(device, **self._options)


@functools.lru_cache(maxsize=4)
def _piano(device: str):
    from torchplan.robot import Robot

    robot = Robot.free_flyer(_scenes.piano_body_spheres(), torch.tensor(_scenes.PIANO_BOUNDS))
    return robot if device == "cpu" else robot.to(device)


class PianoMoverTask(Task):
    """A piano-like rigid body, q = (x, y, z, yaw, pitch, roll), in two rooms with a doorway.

    The distance is ``sqrt(|dx|^2 + (rotation_weight * d_angles)^2)`` with the angle differences
    taken the short way round (yaw, roll) — a task metric, not the rotation geodesic. Level 2
    starts in the room x < 0 and puts the goal in the other one.
    """

    LEVELS: ClassVar[dict[int, Level]] = {
        0: Level((0.2, 0.6), 150),
        1: Level((0.6, 1.5), 250),
        2: Level((0.0, 0.0), 400),
    }
    rotation_weight = 0.5

    def __init__(
        self,
        device: torch.device,
        level: int = 0,
        clearance_cap: float = 0.2,
        collision_mode: str = "auto",
    ) -> None:
        preset = _level(self.LEVELS, level, "PianoMover")
        self.name = "piano_mover"
        self.level = level
        self.robot = _piano(str(device))
        self.dof = 6
        self.lower, self.upper = self.robot.lower, self.robot.upper
        self.continuous = self.robot.continuous
        self.step = torch.tensor([0.04, 0.04, 0.04, 0.05, 0.05, 0.05], device=device)
        self.goal_tolerance = 0.1
        self.cap = float(clearance_cap)
        self.max_steps = preset.max_steps
        self.goal_distance = preset.goal_distance
        self.scene_uniforms = _scenes.PIANO_UNIFORMS
        self.kernel = SphereRobotClearance(
            self.robot, self.cap, self_collision=False, mode=collision_mode
        )
        self._weights = torch.tensor([1.0, 1.0, 1.0, *(3 * [self.rotation_weight])], device=device)
        self._options = dict(
            level=level, clearance_cap=clearance_cap, collision_mode=collision_mode
        )

    def distance(self, a, b):
        return (self.delta(a, b) * self._weights).norm(dim=-1)

    def make_scenes(self, u: torch.Tensor) -> BoxScenes:
        return _scenes.random_piano_rooms(u)

    def clearance(self, q, scenes: BoxScenes, scene_index):
        return self.kernel(q, scenes, scene_index)

    def _upright(self, v: torch.Tensor, x_lo: float, x_hi: float) -> torch.Tensor:
        lo, hi = self.lower, self.upper
        x = x_lo + v[..., 0] * (x_hi - x_lo)
        y = lo[1] + v[..., 1] * (hi[1] - lo[1])
        z = lo[2] + v[..., 2] * (hi[2] - lo[2])
        yaw = (2 * v[..., 3] - 1) * math.pi
        pitch, roll = 0.3 * (2 * v[..., 4] - 1), 0.3 * (2 * v[..., 5] - 1)
        return torch.stack([x, y, z, yaw, pitch, roll], -1)

    def start_candidates(self, u, count):
        v = u.view(u.shape[0], count, 6)
        x_hi = -0.6 if self.level == 2 else float(self.upper[0])
        return self._upright(v, float(self.lower[0]), x_hi)

    def goal_candidates(self, u, start, count):
        n = u.shape[0]
        if self.level == 2:
            v = u.view(n, count, 7)[..., :6]
            return self._upright(v, 0.6, float(self.upper[0]))
        v = u.view(n, count, 7)
        direction = 2 * v[..., :3] - 1
        direction = direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        lo, hi = self.goal_distance
        length = lo + (hi - lo) * v[..., 6:7]
        turn = 0.5 * (2 * v[..., 3:6] - 1)
        goal = start.unsqueeze(1) + torch.cat([direction * length, turn], -1)
        return self.normalize(goal)

    def planning_space(self):
        from torchplan.planners import space_from_robot

        return space_from_robot(self.robot)

    def scene_features(self, scenes: BoxScenes) -> torch.Tensor:
        return _box_features(scenes, self._feature_slots)

    def scene_feature_bounds(self):
        n = 2 + 6 * len(self._feature_slots)
        return torch.full((n,), -3.0, device=self.step.device), torch.full(
            (n,), 3.0, device=self.step.device
        )

    _feature_slots: ClassVar[list[int]] = [
        6,
        7,
        8,
        9,
        10,
    ]  # the door's wall pieces and the furniture

    def to(self, device: torch.device) -> PianoMoverTask:
        return PianoMoverTask(device, **self._options)


class Maze2DTask(Task):
    """A disc robot in a rectangle among discs: random ones drawn per episode, or fixed ones
    given as an array or a file (OMPL's ``circle_obstacles.txt`` reads as is).

    Lengths are relative to the rectangle's size ``L`` (the mean of its sides): the robot's
    radius is ``robot_radius * L``, a full action moves ``0.025 L`` per axis, goal distances and
    tolerance are fractions of L.
    """

    LEVELS: ClassVar[dict[int, Level]] = {
        0: Level((0.15, 0.45), 100),
        1: Level((0.3, 0.7), 150),
        2: Level((0.6, 1.2), 250),
    }
    LEVEL_DISCS: ClassVar[dict] = {0: (6, (0.05, 0.1)), 1: (12, (0.05, 0.1)), 2: (16, (0.04, 0.1))}

    def __init__(
        self,
        device: torch.device,
        level: int = 0,
        obstacles=None,
        bounds=None,
        num_discs: int | None = None,
        disc_radius: tuple[float, float] | None = None,
        robot_radius: float = 0.015,
        clearance_cap: float = 0.1,
    ) -> None:
        preset = _level(self.LEVELS, level, "Maze2D")
        self.name = "maze2d"
        self.dof = 2
        fixed = None
        if obstacles is not None:
            fixed = torch.as_tensor(_scenes.load_discs(obstacles), dtype=torch.float32)
        if bounds is None:
            if fixed is None or fixed.shape[0] == 0:
                b = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
            else:
                lo = (fixed[:, :2] - fixed[:, 2:]).amin(0)
                hi = (fixed[:, :2] + fixed[:, 2:]).amax(0)
                pad = 0.05 * (hi - lo)
                b = torch.stack([lo - pad, hi + pad])
        else:
            try:
                b = torch.as_tensor(bounds, dtype=torch.float32).reshape(2, 2)
            except (TypeError, ValueError, RuntimeError):
                raise InputError(
                    f"Maze2D(bounds): expected [[x_min, y_min], [x_max, y_max]], got {bounds!r}"
                ) from None
            if not bool(torch.isfinite(b).all()) or not bool((b[1] > b[0]).all()):
                raise InputError(f"Maze2D(bounds): expected finite bounds with max > min, got {b}")
        self.bounds = b.to(device)
        scale = float((b[1] - b[0]).mean())
        self.scale = scale
        count, radii = self.LEVEL_DISCS[level]
        if num_discs is not None:
            if isinstance(num_discs, bool) or not isinstance(num_discs, int) or num_discs < 0:
                raise InputError(f"Maze2D(num_discs): expected an int >= 0, got {num_discs!r}")
            count = num_discs
        if disc_radius is not None:
            radii = tuple(float(r) for r in disc_radius)
        self.num_discs = count
        self.disc_radius = (radii[0] * scale, radii[1] * scale)
        if not 0 < robot_radius < 0.5:
            raise InputError(
                f"Maze2D(robot_radius): expected a fraction of the size in (0, 0.5), got "
                f"{robot_radius!r}"
            )
        self.robot_radius = float(robot_radius) * scale
        self.fixed = None if fixed is None else fixed.to(device)
        self.fixed_scene = fixed is not None
        self.lower, self.upper = self.bounds[0], self.bounds[1]
        self.continuous = torch.zeros(2, dtype=torch.bool, device=device)
        self.step = torch.full((2,), 0.025 * scale, device=device)
        self.goal_tolerance = 0.03 * scale
        self.cap = float(clearance_cap) * scale
        self.max_steps = preset.max_steps
        lo, hi = preset.goal_distance
        self.goal_distance = (lo * scale, hi * scale)
        self.scene_uniforms = 3 * max(count, 1)
        self._options = dict(
            level=level,
            obstacles=None if fixed is None else fixed.numpy(),
            bounds=b.tolist(),
            num_discs=num_discs,
            disc_radius=disc_radius,
            robot_radius=robot_radius,
            clearance_cap=clearance_cap,
        )

    def make_scenes(self, u: torch.Tensor) -> DiscScenes:
        if self.fixed is not None:
            return DiscScenes(self.fixed.expand(u.shape[0], *self.fixed.shape))
        box = self.bounds
        return _scenes.random_discs(u, self.num_discs, self.disc_radius, box)

    def clearance(self, q, scenes: DiscScenes, scene_index):
        discs = scenes.discs if scene_index is None else scenes.discs[scene_index]
        return disc_clearance(q, self.robot_radius, discs, self.cap)

    def planning_space(self):
        from torchplan.planners import BoxSpace

        return BoxSpace(self.lower, self.upper, resolution=0.25 * float(self.step[0]))

    def scene_features(self, scenes: DiscScenes) -> torch.Tensor:
        return scenes.discs.flatten(1)

    def scene_feature_bounds(self):
        lo, hi = self.bounds[0], self.bounds[1]
        k = self.num_discs if self.fixed is None else self.fixed.shape[0]
        big = self.scale
        low = torch.stack([lo[0], lo[1], lo.new_tensor(0.0)]).repeat(k)
        high = torch.stack([hi[0], hi[1], hi.new_tensor(big)]).repeat(k)
        return low, high

    def to(self, device: torch.device) -> Maze2DTask:
        return Maze2DTask(device, **self._options)
