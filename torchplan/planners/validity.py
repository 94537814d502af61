"""Validity adapters: what a planner is given (a checker or a function) in the form it calls.

The planners accept a ``tp.CollisionChecker`` (its robot gives the space; its motions can be
certified) or any validity function ``q (B, dof) -> (B,) bool`` with a space. :class:`Validity`
wraps either into ``validate(q (M, dof), problem (M,) | None) -> (M,) bool``, the form the local
planners call, and for stacked worlds packs each configuration into its problem's row. A
configuration holding NaN or inf is invalid whatever the function says.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from torchplan.errors import InputError, describe
from torchplan.planners.certify import MotionCertifier
from torchplan.planners.prm_config import PRMConfig
from torchplan.planners.space import ConfigSpace, space_from_robot

__all__ = [
    "Validity",
    "certifier_for",
    "check_validity_output",
    "is_checker",
    "resolve_validity",
    "stacked_checker",
]


def is_checker(obj) -> bool:
    """Whether ``obj`` looks like a ``tp.CollisionChecker`` (it has ``is_valid`` and ``robot``)."""
    return hasattr(obj, "is_valid") and hasattr(obj, "robot")


def check_validity_output(out, name: str, shape: tuple[int, ...], device) -> torch.Tensor:
    """``out`` if it is a bool tensor of ``shape`` on ``device``, else an InputError."""
    if not isinstance(out, torch.Tensor) or out.dtype != torch.bool or tuple(out.shape) != shape:
        raise InputError(
            f"{name}: the validity function must return a bool tensor of shape {shape}, got "
            f"{describe(out)}"
        )
    if out.device != device:
        raise InputError(
            f"{name}: the validity function returned a tensor on {out.device}, expected {device}"
        )
    return out


class Validity:
    """Wraps the user's validity into ``validate(q (M, dof), problem (M,) | None) -> (M,)``.

    ``stacked`` validity functions take (P, M, dof) and answer (P, M): one row per world.
    """

    def __init__(self, fn: Callable, num_problems: int, stacked: bool, device, batch_size: int):
        self.fn, self.num_problems, self.stacked = fn, num_problems, stacked
        self.device, self.batch_size = device, batch_size

    def _call(self, q: torch.Tensor) -> torch.Tensor:
        out = self.fn(q)
        out = check_validity_output(out, "validity", tuple(q.shape[:-1]), self.device)
        return out & torch.isfinite(q).all(-1)  # a non-finite configuration is never valid

    def __call__(self, q: torch.Tensor, problem: torch.Tensor | None) -> torch.Tensor:
        if not self.stacked:
            return self._call(q)
        p_count, m = self.num_problems, q.shape[0]
        if m == 0:
            return torch.zeros(0, dtype=torch.bool, device=q.device)
        if problem is None:
            raise AssertionError("stacked validity needs the problem of every configuration")
        order = torch.argsort(problem, stable=True)
        pb = problem[order]
        counts = torch.bincount(pb, minlength=p_count)
        width = int(counts.max())
        start = torch.cumsum(counts, 0) - counts
        pos = torch.arange(m, device=q.device) - start[pb]
        packed = q[order[0]].expand(p_count, width, q.shape[1]).clone()  # filler: a real state
        packed[pb, pos] = q[order]
        ok = self._call(packed)[pb, pos]
        out = torch.empty_like(ok)
        out[order] = ok
        return out

    def all_problems(self, q: torch.Tensor) -> torch.Tensor:
        """(M, dof) -> (P, M): validity of every configuration in every problem, in batches."""
        outs = []
        for s in range(0, q.shape[0], self.batch_size):
            part = q[s : s + self.batch_size]
            if self.stacked:
                outs.append(self._call(part.expand(self.num_problems, *part.shape)))
            else:
                outs.append(self._call(part)[None])
        if not outs:
            return torch.zeros(self.num_problems, 0, dtype=torch.bool, device=q.device)
        return torch.cat(outs, 1)


def resolve_validity(checker_or_validity, space: ConfigSpace | None, name: str):
    """(validity function, space) from a CollisionChecker or a function plus a space."""
    if is_checker(checker_or_validity):
        robot = checker_or_validity.robot
        if space is None:
            space = space_from_robot(robot)
        elif space.dof != robot.dof:
            raise InputError(f"{name}(space): dof {space.dof} differs from the robot's {robot.dof}")
        return checker_or_validity.is_valid, space
    if callable(checker_or_validity):
        if space is None:
            raise InputError(
                f"{name}: a validity function needs a configuration space: pass "
                "space=BoxSpace(...) or SE3Space(...)"
            )
        return checker_or_validity, space
    raise InputError(
        f"{name}: expected a CollisionChecker or a validity function (B, dof) -> (B,) bool, got "
        f"{describe(checker_or_validity)}"
    )


def certifier_for(
    checker_or_validity, space: ConfigSpace, config: PRMConfig, name: str
) -> MotionCertifier | None:
    """The planner's MotionCertifier per ``config.certify``, or None (resolution checks)."""
    if config.certify is False:
        return None
    certifier = None
    checker = checker_or_validity
    owner = getattr(checker, "__self__", None)  # a checker's own bound is_valid counts as it
    if is_checker(owner) and getattr(checker, "__name__", "") == "is_valid":
        checker = owner
    if is_checker(checker):
        certifier = MotionCertifier.for_checker(checker, space)
    if certifier is None and config.certify is True:
        raise InputError(
            f"{name}: PRMConfig(certify=True) needs a CollisionChecker whose robot and space "
            f"admit a motion bound (a tp.Robot in its joint box or a free flyer in an SE3Space); "
            f"got {describe(checker_or_validity)} in {space!r}"
        )
    return certifier


def stacked_checker(problems: Sequence):
    """One ``CollisionChecker`` on the stacked worlds of problems with .robot and .world."""
    # imported here: the collision layer loads the robot's kinematics, which a planner given
    # a plain validity function never needs
    from torchplan.collision import CollisionChecker
    from torchplan.world import World

    robots = [getattr(p, "robot", None) for p in problems]
    worlds = [getattr(p, "world", None) for p in problems]
    if any(r is None for r in robots) or any(w is None for w in worlds):
        raise InputError(
            "plan_batch(problems): every problem needs a robot and a world; for problems given "
            "by validity functions pass one stacked validity q (P, M, dof) -> (P, M) bool with "
            "starts, goals and space"
        )
    if any(r.dof != robots[0].dof for r in robots):
        raise InputError(
            f"plan_batch(problems): the robots differ in dof: {[r.dof for r in robots]}"
        )
    return CollisionChecker(robots[0], World.stack(worlds))
