"""OMPL's PRM as a baseline for ``torchplan bench prm``, driven by torchplan's validity checks."""

from __future__ import annotations

import math
import time

import torch

__all__ = ["OMPLPlanner", "ompl_available"]


def ompl_available() -> bool:
    try:
        import ompl.base
        import ompl.geometric  # noqa: F401
    except ImportError:
        return False
    return True


class OMPLPlanner:
    """OMPL's PRM on a ``tp.scenes.Problem``, validity from torchplan's checker.

    The state validity checker calls ``problem.is_valid`` on one state; the motion validator
    checks the states of an edge along torchplan's own geodesic (linear for joints; linear
    translation and slerp for SE(3), which is OMPL's interpolation too) at the planner's
    resolution, all in one batched call, so OMPL checks what torchplan's PRM would check.
    ``k`` is OMPL PRM's ``max_nearest_neighbors``.
    """

    def __init__(self, problem, *, k: int = 15, seed: int = 0) -> None:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        from torchplan.planners import SE3Space

        ou.setLogLevel(ou.LOG_NONE)
        try:
            ou.RNG.setSeed(int(seed) + 1)  # OMPL needs a seed > 0; set before any sampler
        except Exception:  # seeding after the first sampler raises; runs are then unseeded
            pass
        self.problem, self.space = problem, problem.config_space()
        self.validity = problem.validity_fn()
        self.se3 = isinstance(self.space, SE3Space)
        lower = self.space.lower.detach().cpu().tolist()
        upper = self.space.upper.detach().cpu().tolist()
        if self.se3:
            state_space = ob.SE3StateSpace()
            bounds = ob.RealVectorBounds(3)
        else:
            state_space = ob.RealVectorStateSpace(self.space.dof)
            bounds = ob.RealVectorBounds(self.space.dof)
        for i, (lo, hi) in enumerate(zip(lower, upper)):
            bounds.setLow(i, lo)
            bounds.setHigh(i, hi)
        state_space.setBounds(bounds)
        self._ob, self._og = ob, og
        self.state_space = state_space
        self.si = ob.SpaceInformation(state_space)
        self.si.setStateValidityChecker(self._state_valid)
        outer = self

        class _Motion(ob.MotionValidator):
            def checkMotion(self, s1, s2, *rest):
                return outer._motion_valid(s1, s2)

        self._motion = _Motion(self.si)  # OMPL keeps a reference; so must we
        self.si.setMotionValidator(self._motion)
        self.si.setup()
        self.k = k
        self.state_checks = 0
        self.motion_checks = 0

    # conversions between OMPL states and torchplan configurations
    def _to_q(self, state) -> list[float]:
        if not self.se3:
            return [state[i] for i in range(self.space.dof)]
        r = state.rotation()
        quat = torch.tensor([[r.w, r.x, r.y, r.z]], dtype=torch.float64)
        from torchplan._rotations import matrix_to_euler, quat_wxyz_to_matrix

        euler = matrix_to_euler(quat_wxyz_to_matrix(quat))[0].tolist()
        return [state.getX(), state.getY(), state.getZ(), *euler]

    def _from_q(self, q: torch.Tensor):
        state = self.si.allocState()
        values = q.detach().cpu().double()
        if not self.se3:
            for i, v in enumerate(values.tolist()):
                state[i] = v
            return state
        from torchplan._rotations import euler_to_quaternion

        w, x, y, z = euler_to_quaternion(values[3:][None])[0].tolist()
        state.setXYZ(*values[:3].tolist())
        rot = state.rotation()
        rot.w, rot.x, rot.y, rot.z = w, x, y, z
        return state

    def _tensor(self, rows: list[list[float]]) -> torch.Tensor:
        return torch.tensor(rows, dtype=self.space.dtype, device=self.space.device)

    def _state_valid(self, state) -> bool:
        self.state_checks += 1
        q = self._tensor([self._to_q(state)])
        return bool(self.space.contains(q)[0]) and bool(self.validity(q)[0])

    def _motion_valid(self, s1, s2) -> bool:
        self.motion_checks += 1
        ab = self._tensor([self._to_q(s1), self._to_q(s2)])
        a, b = ab[:1], ab[1:]
        steps = max(1, math.ceil(float(self.space.distance(a, b)[0]) / self.space.resolution))
        if steps < 2:
            return bool(self.validity(b)[0])
        t = torch.arange(1, steps + 1, dtype=ab.dtype, device=ab.device) / steps
        states = self.space.interpolate(a.expand(steps, -1), b.expand(steps, -1), t)
        return bool(self.validity(states).all())

    def _planner(self, start: torch.Tensor, goal: torch.Tensor):
        ob, og = self._ob, self._og
        pdef = ob.ProblemDefinition(self.si)
        self._keep = (self._from_q(start), self._from_q(goal))
        pdef.setStartAndGoalStates(*self._keep)
        objective = ob.PathLengthOptimizationObjective(self.si)
        objective.setCostThreshold(ob.Cost(float("inf")))  # stop at the first solution
        pdef.setOptimizationObjective(objective)
        planner = og.PRM(self.si)
        planner.setMaxNearestNeighbors(self.k)
        planner.setProblemDefinition(pdef)
        planner.setup()
        return planner, pdef

    def _path(self, pdef) -> torch.Tensor | None:
        if not pdef.hasExactSolution():
            return None
        path = pdef.getSolutionPath()
        rows = [self._to_q(path.getState(i)) for i in range(path.getStateCount())]
        return self._tensor(rows)

    def solve(self, start: torch.Tensor, goal: torch.Tensor, time_limit: float) -> dict:
        """One query from scratch: OMPL PRM's ``solve(time_limit)``."""
        planner, pdef = self._planner(start, goal)
        t0 = time.perf_counter()
        planner.solve(float(time_limit))
        wall = time.perf_counter() - t0
        path = self._path(pdef)
        return {
            "success": path is not None,
            "time_s": wall,
            "milestones": int(planner.milestoneCount()),
            "path": path,
        }

    def solve_with_milestones(
        self, start: torch.Tensor, goal: torch.Tensor, milestones: int, time_limit: float
    ) -> dict:
        """Grow the roadmap to ``milestones`` (or until ``time_limit``), then query it."""
        planner, pdef = self._planner(start, goal)
        t0 = time.perf_counter()
        while planner.milestoneCount() < milestones + 2:  # the start and goal count as two
            if time.perf_counter() - t0 > time_limit:
                break
            planner.growRoadmap(0.05)
        build = time.perf_counter() - t0
        left = max(time_limit - build, 0.01)
        t1 = time.perf_counter()
        planner.solve(left)
        query = time.perf_counter() - t1
        path = self._path(pdef)
        return {
            "success": path is not None,
            "build_s": build,
            "query_s": query,
            "time_s": build + query,
            "milestones": int(planner.milestoneCount()),
            "path": path,
        }


# --- torchplan runs ----------------------------------------------------------------------------
