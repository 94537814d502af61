"""A planning problem: what to plan for (robot and world, or a validity function and a space) and
the queries (start, goal), with the helpers every consumer needs (checker, space, path checks)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch

from torchplan.errors import InputError, ProblemError, check_tensor, describe

__all__ = ["Problem", "ProblemError"]


@dataclass
class Problem:
    """A motion planning problem.

    Either ``robot`` and ``world`` are given (the planner checks with a ``tp.CollisionChecker``
    and plans in ``space_from_robot(robot)``), or ``validity`` and ``space`` are (a batched
    ``(B, dof) -> (B,) bool`` function, e.g. the 2-D disc world).

    Attributes:
        name: short identifier, e.g. ``"piano"`` or ``"box_panda/0001"``.
        start, goal: (dof,) one query, or (B, dof) B queries on the same world.
        robot: a ``tp.Robot`` or None.
        world: a ``tp.World`` or None.
        space: the configuration space; None = derived from the robot.
        validity: a validity function; None = the collision checker's ``is_valid``.
        description: one sentence for people.
        info: anything else worth keeping (source files, counts, parameters).
    """

    name: str
    start: torch.Tensor
    goal: torch.Tensor
    robot: Any = None
    world: Any = None
    space: Any = None
    validity: Callable[[torch.Tensor], torch.Tensor] | None = None
    description: str = ""
    info: dict = field(default_factory=dict)
    _checkers: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.robot is None and (self.validity is None or self.space is None):
            raise InputError(
                f"Problem({self.name!r}): give a robot (and world), or a validity function and "
                "a space"
            )
        if self.robot is not None and self.validity is None and self.world is None:
            raise InputError(f"Problem({self.name!r}): a robot needs a world to check against")
        dof = self.dof
        for label in ("start", "goal"):
            value = getattr(self, label)
            if not isinstance(value, torch.Tensor):
                value = torch.as_tensor(value, dtype=torch.get_default_dtype())
                setattr(self, label, value)
            check_tensor(value, f"Problem({label})", floating=True)
            if value.dim() not in (1, 2) or value.shape[-1] != dof:
                raise InputError(
                    f"Problem({label}): expected shape ({dof},) or (B, {dof}), got "
                    f"{describe(value)}"
                )

    # ------------------------------------------------------------------ what to plan with
    @property
    def dof(self) -> int:
        if self.space is not None:
            return int(self.space.dof)
        return int(self.robot.dof)

    @property
    def num_queries(self) -> int:
        """B, the number of start/goal pairs (1 for a single (dof,) query)."""
        return 1 if self.start.dim() == 1 else int(self.start.shape[0])

    @property
    def device(self) -> torch.device:
        return self.start.device

    def checker(self, margin: float = 0.0):
        """The ``tp.CollisionChecker`` of robot and world (made once per margin)."""
        if self.robot is None or self.world is None:
            raise InputError(f"Problem({self.name!r}).checker: this problem has no robot/world")
        key = float(margin)
        if key not in self._checkers:
            from torchplan.collision import CollisionChecker

            self._checkers[key] = CollisionChecker(self.robot, self.world, margin=key)
        return self._checkers[key]

    def config_space(self):
        """The configuration space: ``space`` or ``space_from_robot(robot)`` (made once)."""
        if self.space is None:
            from torchplan.planners import space_from_robot

            self.space = space_from_robot(self.robot)
        return self.space

    def validity_fn(self, margin: float = 0.0) -> Callable[[torch.Tensor], torch.Tensor]:
        """``q (B, dof) -> (B,) bool``: ``validity`` or the checker's ``is_valid``.

        ``margin`` (m, >= 0) inflates the obstacles: robot problems use ``checker(margin)``,
        validity functions with an ``inflated(margin)`` method (the disc world's) that;
        others accept only 0.
        """
        if not (isinstance(margin, (int, float)) and margin >= 0):
            raise InputError(f"Problem.validity_fn(margin): expected a number >= 0, got {margin!r}")
        if self.validity is None:
            return self.checker(margin).is_valid
        if margin == 0:
            return self.validity
        if hasattr(self.validity, "inflated"):
            return self.validity.inflated(float(margin))
        raise InputError(
            f"Problem({self.name!r}).validity_fn(margin={margin}): its validity function cannot "
            "be inflated (it has no inflated(margin) method)"
        )

    def is_valid(self, q: torch.Tensor) -> torch.Tensor:
        """(B,) bool validity of q (B, dof)."""
        return self.validity_fn()(q)

    def clearance(self, q: torch.Tensor) -> torch.Tensor | None:
        """(B,) signed distance (m) of q (B, dof) to the nearest obstacle, when known: the
        checker's ``distance`` for robots, ``validity.clearance`` for the disc world, else None."""
        if self.validity is None:
            return self.checker().distance(q)
        if hasattr(self.validity, "clearance"):
            return self.validity.clearance(q)
        return None

    def prm(self, config=None, *, validity: Callable | None = None, margin: float = 0.0):
        """A ``tp.PRM`` for this problem.

        ``margin`` (m): plan against obstacles inflated by this much (see :meth:`validity_fn`).
        Discrete motion checks at the planner's resolution can graze an obstacle between two
        checked states; with a margin of at least half the distance a body point moves between
        them, they cannot (for a point in the plane: half the resolution). ``validity``
        replaces the problem's own (e.g. to count calls); it must answer the same.
        """
        from torchplan.planners import PRM

        fn = validity if validity is not None else self.validity_fn(margin)
        return PRM(fn, config, space=self.config_space())

    # ------------------------------------------------------------------ checking answers
    def path_is_valid(self, path: torch.Tensor, resolution: float | None = None) -> bool:
        """Whether a path (L, dof) is valid: every state, and every motion between states.

        The path is first densified along the space's geodesics to ``resolution`` (default: a
        quarter of the space's own resolution, finer than the planner checked), then every
        dense state is checked, and with a robot each step between dense states is checked
        again by ``checker.is_motion_valid`` (straight in joint space, an independent
        interpolation) at a tenth of the dense spacing in joint units.
        """
        from torchplan.planners import interpolate_path

        path = check_tensor(path, "Problem.path_is_valid(path)", shape=("L", self.dof))
        if path.shape[0] == 0:
            return False
        space = self.config_space()
        res = space.resolution / 4 if resolution is None else float(resolution)
        if not res > 0:
            raise InputError(f"Problem.path_is_valid(resolution): expected > 0, got {resolution}")
        lengths = torch.tensor([path.shape[0]], device=path.device)
        dense, n = interpolate_path(space, path[None], lengths, res)
        dense = dense[0, : int(n[0])]
        if not bool(space.contains(dense).all()):
            return False
        if not bool(self.is_valid(dense).all()):
            return False
        if self.robot is not None and self.world is not None and dense.shape[0] > 1:
            checker = self.checker()
            q0, q1 = dense[:-1], dense[1:]
            step = float(_joint_step(q0, q1, self.robot).max()) if q0.shape[0] else 0.0
            fine = max(step / 10, 1e-4)
            if not bool(checker.is_motion_valid(q0, q1, resolution=fine).all()):
                return False
        return True

    def path_clearance(self, path: torch.Tensor, resolution: float | None = None) -> float | None:
        """The smallest clearance (m; negative = penetration depth) along a path (L, dof),
        densified like :meth:`path_is_valid`; None when the problem knows no distances."""
        from torchplan.planners import interpolate_path

        path = check_tensor(path, "Problem.path_clearance(path)", shape=("L", self.dof))
        space = self.config_space()
        res = space.resolution / 16 if resolution is None else float(resolution)
        lengths = torch.tensor([path.shape[0]], device=path.device)
        dense, n = interpolate_path(space, path[None], lengths, res)
        with torch.no_grad():
            clear = self.clearance(dense[0, : int(n[0])])
        return None if clear is None else float(clear.min())

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None):
        """A copy of the problem on another device / dtype (robot, world, space, queries)."""
        moved = Problem(
            name=self.name,
            start=self.start.to(device=device, dtype=dtype),
            goal=self.goal.to(device=device, dtype=dtype),
            robot=None if self.robot is None else self.robot.to(device=device, dtype=dtype),
            world=None if self.world is None else self.world.to(device=device, dtype=dtype),
            space=None if self.space is None else self.space.to(device=device, dtype=dtype),
            validity=_moved_validity(self.validity, device, dtype),
            description=self.description,
            info=dict(self.info),
        )
        return moved

    def __repr__(self) -> str:
        what = (
            f"robot={getattr(self.robot, 'name', type(self.robot).__name__)}, world={self.world}"
            if self.robot is not None
            else f"space={self.space}"
        )
        return (
            f"Problem({self.name!r}, dof={self.dof}, queries={self.num_queries}, {what}, "
            f"{self.device})"
        )


def _joint_step(q0: torch.Tensor, q1: torch.Tensor, robot) -> torch.Tensor:
    """Joint-space length of each step (continuous joints the short way)."""
    import math

    delta = q1 - q0
    wrap = robot.continuous.to(device=delta.device)
    if bool(wrap.any()):
        short = torch.remainder(delta + math.pi, 2 * math.pi) - math.pi
        delta = torch.where(wrap, short, delta)
    return delta.norm(dim=-1)


def _moved_validity(fn, device, dtype):
    """A validity that knows how to move (has ``.to``) is moved; others are kept as they are."""
    if fn is not None and hasattr(fn, "to"):
        return fn.to(device=device, dtype=dtype)
    return fn
