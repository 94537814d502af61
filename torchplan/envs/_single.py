"""One environment, numpy in and out: :class:`PlanningEnv` and its three registered tasks.

It runs the batched core (``_core``) with one environment, so it behaves exactly like any one
environment of the native :class:`~torchplan.envs.PlanningVectorEnv`.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch

from torchplan.envs._core import MAX_SEED, EnvCore, make_core
from torchplan.errors import DTypeError, InputError, NonFiniteError, ShapeError, describe

__all__ = ["Maze2DEnv", "PandaReachEnv", "PianoMoverEnv", "PlanningEnv", "check_seed", "spaces_of"]


def check_seed(seed: object, name: str) -> int:
    """An int seed in [0, 2**32 - 1], else InputError."""
    if isinstance(seed, np.integer):
        seed = int(seed)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise InputError(f"{name}: expected an int seed in [0, {MAX_SEED}], got {seed!r}")
    if not 0 <= seed <= MAX_SEED:
        raise InputError(f"{name}: expected a seed in [0, {MAX_SEED}], got {seed}")
    return seed


def spaces_of(core: EnvCore) -> tuple[gym.spaces.Dict, gym.spaces.Box]:
    """The single environment's observation and action spaces."""
    low, high = (b.detach().cpu().numpy().astype(np.float32) for b in core.bounds())
    qlo = core.task.lower.detach().cpu().numpy().astype(np.float32)
    qhi = core.task.upper.detach().cpu().numpy().astype(np.float32)
    obs = gym.spaces.Dict(
        {
            "observation": gym.spaces.Box(low, high, dtype=np.float32),
            "achieved_goal": gym.spaces.Box(qlo, qhi, dtype=np.float32),
            "desired_goal": gym.spaces.Box(qlo, qhi, dtype=np.float32),
        }
    )
    return obs, gym.spaces.Box(-1.0, 1.0, (core.dof,), dtype=np.float32)


def reward_from_goals(core: EnvCore, achieved, desired, info) -> torch.Tensor:
    """The reward of goals (..., dof) (numpy or torch), with ``info``'s collision flags when
    given (a dict, or a sequence of dicts, or None)."""
    a = torch.as_tensor(
        np.asarray(achieved) if not isinstance(achieved, torch.Tensor) else achieved
    )
    d = torch.as_tensor(np.asarray(desired) if not isinstance(desired, torch.Tensor) else desired)
    a, d = a.to(core.device, torch.float32), d.to(core.device, torch.float32)
    if a.shape[-1:] != (core.dof,) or a.shape != d.shape:
        raise ShapeError(
            f"compute_reward: expected achieved_goal and desired_goal of one shape (..., "
            f"{core.dof}), got {describe(a)} and {describe(d)}"
        )
    collision = None
    if isinstance(info, dict) and "collision" in info:
        collision = torch.as_tensor(np.asarray(info["collision"]), device=core.device)
    elif isinstance(info, (list, tuple, np.ndarray)) and len(info) and isinstance(info[0], dict):
        flags = [bool(i.get("collision", False)) for i in info]
        collision = torch.tensor(flags, device=core.device).reshape(a.shape[:-1])
    if collision is not None and collision.shape != a.shape[:-1]:
        collision = None
    return core.reward(core.task.distance(a, d), collision)


class PlanningEnv(gym.Env):
    """A planning task as a goal-conditioned Gymnasium environment.

    Observation: a Dict of float32 vectors ``observation`` = (configuration (dof), clearance
    (1, metres, clipped to the task's cap), with ``planner_hint=True`` the planner's next
    waypoint (dof)); ``achieved_goal`` = the configuration; ``desired_goal`` = the goal
    configuration. Action: ``Box(-1, 1, (dof,))``, a step of ``action * step`` (clipped to
    [-1, 1]); a step into a collision is blocked (the robot stays) and flagged.

    info: ``is_success``, ``collision`` (bools). Keyword arguments: the
    :class:`~torchplan.envs.EnvConfig` fields and the task's own (``level``, ...).
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 10}
    task_name = ""

    def __init__(self, render_mode: str | None = None, device: Any = "cpu", **kwargs: Any):
        name = type(self).__name__
        if render_mode not in (None, "rgb_array"):
            raise InputError(
                f"{name}(render_mode): expected None or 'rgb_array', got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.core = make_core(self.task_name, 1, device, kwargs, name, vector=False)
        self.observation_space, self.action_space = spaces_of(self.core)
        self._started = False
        self._all = torch.ones(1, dtype=torch.bool, device=self.core.device)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        name = f"{type(self).__name__}.reset"
        if seed is not None:
            seed = check_seed(seed, f"{name}(seed)")
        if options:
            raise InputError(
                f"{name}(options): this environment takes no options, got {sorted(options)}"
            )
        super().reset(seed=seed)
        if seed is None and not self._started:
            seed = int(self.np_random.integers(0, MAX_SEED, endpoint=True))
        seeds = None if seed is None else torch.tensor([seed], device=self.core.device)
        self.core.begin(self._all, seeds)
        self._started = True
        return self._obs(), self._info()

    def step(self, action):
        if not self._started:
            raise InputError(f"{type(self).__name__}.step: call reset() first")
        a = self.check_action(action)
        reward, terminated, truncated = self.core.step(a)
        return (
            self._obs(),
            float(reward[0]),
            bool(terminated[0]),
            bool(truncated[0]),
            self._info(),
        )

    def compute_reward(self, achieved_goal, desired_goal, info):
        """Rewards for goal pairs (..., dof): vectorised, for hindsight relabelling (HER).

        Returns a float for one pair, a float32 array of shape (...) for a batch."""
        out = reward_from_goals(self.core, achieved_goal, desired_goal, info).cpu().numpy()
        return float(out) if out.ndim == 0 else out.astype(np.float32)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from torchplan.envs._render import render_frame

        return render_frame(self.core, 0)

    # ------------------------------------------------------------------ planner in the loop
    def expert_action(self, obs: dict | None = None) -> np.ndarray:
        """The planner's next step (dof,) float32 from the configuration in ``obs`` (default:
        the current one): along the PRM path to the goal, planned on first use per episode."""
        q = None
        if obs is not None:
            q = torch.as_tensor(np.asarray(obs["achieved_goal"], dtype=np.float32))
            q = q.reshape(1, self.core.dof).to(self.core.device)
        return self.core.expert_action(q)[0].cpu().numpy().astype(np.float32)

    @property
    def planned_path(self) -> np.ndarray | None:
        """The current episode's planned path (L, dof), or None before planning."""
        if not bool(self.core.planned[0]):
            return None
        return self.core.path[0, : int(self.core.path_len[0])].cpu().numpy()

    # ------------------------------------------------------------------ helpers
    def check_action(self, action) -> torch.Tensor:
        """The action validated (shape (dof,), floating, finite) as a (1, dof) tensor on the
        env's device; raises an InputError naming the argument otherwise."""
        name = f"{type(self).__name__}.step(action)"
        dof = self.core.dof
        if isinstance(action, torch.Tensor):
            action = action.detach().cpu().numpy()
        try:
            a = np.asarray(action)
        except (TypeError, ValueError):
            raise InputError(
                f"{name}: expected an array of shape ({dof},), got {describe(action)}"
            ) from None
        if a.shape != (dof,):
            raise ShapeError(f"{name}: expected shape ({dof},), got shape {a.shape}, {a.dtype}")
        if not np.issubdtype(a.dtype, np.floating):
            raise DTypeError(f"{name}: expected a floating array of shape ({dof},), got {a.dtype}")
        if not np.isfinite(a).all():
            raise NonFiniteError(f"{name}: expected finite values, got {a.tolist()}")
        t = torch.as_tensor(np.clip(a, -1.0, 1.0).astype(np.float32)).to(self.core.device)
        return t.unsqueeze(0)

    def _obs(self) -> dict[str, np.ndarray]:
        return {k: v[0].cpu().numpy() for k, v in self.core.observation().items()}

    def _info(self) -> dict[str, Any]:
        return {
            "is_success": bool(self.core.success[0]),
            "collision": bool(self.core.collision[0]),
        }


class PandaReachEnv(PlanningEnv):
    """``torchplan/PandaReach-v0``: the Panda reaches a goal configuration in a table, shelf or
    cage scene drawn anew each episode. Task arguments: ``level`` (0-2), ``scene_types``,
    ``yaw_range``, ``clearance_cap``, ``self_collision``, ``collision_mode``."""

    task_name = "panda_reach"


class Maze2DEnv(PlanningEnv):
    """``torchplan/Maze2D-v0``: a disc robot among discs (random per episode, or ``obstacles``
    from an array or a file). Task arguments: ``level``, ``obstacles``, ``bounds``, ``num_discs``,
    ``disc_radius``, ``robot_radius``, ``clearance_cap``."""

    task_name = "maze2d"


class PianoMoverEnv(PlanningEnv):
    """``torchplan/PianoMover-v0``: a piano-like rigid body, q = (x, y, z, yaw, pitch, roll), in
    two rooms joined by a doorway. Task arguments: ``level``, ``clearance_cap``,
    ``collision_mode``."""

    task_name = "piano_mover"
