"""The planner as the executor of large actions, as in MoPA-RL (Yamada et al., 2020).

:class:`PlannerActionWrapper` widens what one action can ask for: a small action (largest
component at most ``threshold``) is an ordinary step, rescaled so that ``threshold`` means a
full step; a larger one names a target ``q + action * reach * step`` that the planner connects
to (straight line first, then the PRM) and the environment then follows step by step, all
inside this one call. The rewards of those steps add up; ``info["planner_steps"]`` says how
many steps the call took and ``info["planner_failed"]`` whether no path was found (the robot
then stays and one step passes).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from torchplan.envs._single import PlanningEnv
from torchplan.errors import InputError, describe

__all__ = ["PlannerActionWrapper"]


class PlannerActionWrapper(gym.Wrapper):
    """Large actions carried out by the motion planner (MoPA-RL's action space).

    env: a torchplan single environment (``gymnasium.make("torchplan/...")`` works);
    threshold: in (0, 1], the largest action component of a direct step; reach: how many full
    steps the largest planned action spans per coordinate (> 1).
    """

    def __init__(self, env: gym.Env, threshold: float = 0.5, reach: float = 10.0) -> None:
        if not isinstance(env.unwrapped, PlanningEnv):
            raise InputError(
                f"PlannerActionWrapper(env): expected a torchplan environment, got "
                f"{describe(env.unwrapped)}"
            )
        if not isinstance(threshold, (int, float)) or not 0 < threshold <= 1:
            raise InputError(
                f"PlannerActionWrapper(threshold): expected a number in (0, 1], got {threshold!r}"
            )
        if not isinstance(reach, (int, float)) or not reach > 1:
            raise InputError(f"PlannerActionWrapper(reach): expected a number > 1, got {reach!r}")
        super().__init__(env)
        self.threshold, self.reach = float(threshold), float(reach)

    def step(self, action):
        core = self.env.unwrapped.core
        a = self.env.unwrapped.check_action(action)[0]
        if float(a.abs().max()) <= self.threshold:
            obs, reward, terminated, truncated, info = self.env.step(
                (a / self.threshold).cpu().numpy()
            )
            info.update(planner_steps=0, planner_failed=False)
            return obs, reward, terminated, truncated, info
        task = core.task
        q = core.q[:1]
        target = task.normalize(q + a * self.reach * task.step)
        path, length, ok = core.plan_paths(q, target, core.scenes)
        if not bool(ok[0]):
            obs, reward, terminated, truncated, info = self.env.step(np.zeros(core.dof, np.float32))
            info.update(planner_steps=1, planner_failed=True)
            return obs, reward, terminated, truncated, info
        total, steps = 0.0, 0
        states = path[0, : int(length[0])]
        for k in range(1, states.shape[0]):  # a Python loop over one path's steps
            step = (task.delta(core.q[0], states[k]) / task.step).clamp(-1, 1)
            obs, reward, terminated, truncated, info = self.env.step(step.cpu().numpy())
            total += reward
            steps += 1
            if terminated or truncated:
                break
        if steps == 0:  # the target is where the robot is
            obs, total, terminated, truncated, info = self.env.step(np.zeros(core.dof, np.float32))
            steps = 1
        info.update(planner_steps=steps, planner_failed=False)
        return obs, float(total), terminated, truncated, info

    def expert_action(self, obs=None) -> np.ndarray:
        """The planner's next step, rescaled into this wrapper's direct-step range."""
        return (self.env.unwrapped.expert_action(obs) * self.threshold).astype(np.float32)
