"""The native batched environment, torch in and out, and its adapters to numpy and to
stable-baselines3.

:class:`PlanningVectorEnv` is a :class:`gymnasium.vector.VectorEnv` whose N environments are
rows of tensors on one device (``gymnasium.make_vec(id, num_envs=4096, device="cuda")``).
Autoreset is same-step (``metadata["autoreset_mode"] = AutoresetMode.SAME_STEP``): an episode
that ends in a step is reset in that step; the observation returned is the new episode's
first, the last one of the ended episode is in ``info["final_obs"]`` (a dict of (N, ...)
tensors whose rows are meaningful where ``info["_final_obs"]`` is True), and its info in
``info["final_info"]`` / ``info["_final_info"]``, as :class:`gymnasium.vector.SyncVectorEnv`
lays them out in this mode.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from torchplan.envs._core import MAX_SEED, make_core
from torchplan.envs._single import check_seed, reward_from_goals, spaces_of
from torchplan.errors import DTypeError, InputError, ShapeError, check_positive_int, describe

__all__ = [
    "Maze2DVectorEnv",
    "NumpyVectorEnv",
    "PandaReachVectorEnv",
    "PianoMoverVectorEnv",
    "PlanningVectorEnv",
    "success_rate",
    "to_sb3",
]

_RESET_OPTIONS = {"reset_mask"}


class PlanningVectorEnv(VectorEnv):
    """N environments of a planning task as one batch of tensors on ``device``.

    ``reset(seed=s)`` seeds environment i with ``s + i`` (``seed`` may also be a list of N
    ints); ``reset(options={"reset_mask": mask})`` resets only the environments where the (N,)
    bool mask is True and returns every environment's observation. ``step(actions)`` takes an
    (N, dof) floating tensor on the device. Observations are dicts of float32 tensors, rewards
    (N,) float32, terminated / truncated (N,) bool; infos hold ``is_success`` and
    ``collision`` (N,) bool tensors with their ``_`` masks.

    Environment i lives exactly the episodes of a single :class:`PlanningEnv` seeded with the
    same seed (given the same actions).
    """

    metadata: ClassVar[dict] = {
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "autoreset_mode": AutoresetMode.SAME_STEP,
    }
    task_name = ""

    def __init__(
        self,
        num_envs: int = 1,
        device: Any = "cpu",
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        name = type(self).__name__
        self.num_envs = check_positive_int(num_envs, f"{name}(num_envs)")
        if render_mode not in (None, "rgb_array"):
            raise InputError(
                f"{name}(render_mode): expected None or 'rgb_array', got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.core = make_core(self.task_name, self.num_envs, device, kwargs, name)
        self.device = self.core.device
        self.single_observation_space, self.single_action_space = spaces_of(self.core)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._started = False
        self._all = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        name = f"{type(self).__name__}.reset"
        mask = self._all
        options = dict(options or {})
        unknown = set(options) - _RESET_OPTIONS
        if unknown:
            raise InputError(
                f"{name}(options): unknown option(s) {sorted(unknown)}; known: "
                f"{sorted(_RESET_OPTIONS)}"
            )
        if "reset_mask" in options:
            mask = self._check_mask(options["reset_mask"], f"{name}(options['reset_mask'])")
        seeds = self._seeds(seed, name)
        super().reset(seed=None if seed is None else int(seeds[0]))
        if seeds is None and not self._started:
            first = int(self.np_random.integers(0, MAX_SEED - self.num_envs, endpoint=True))
            seeds = torch.arange(first, first + self.num_envs, device=self.device)
        if not self._started and not bool(mask.all()):
            raise InputError(f"{name}: the first reset must reset every environment")
        self.core.begin(mask, seeds)
        self._started = True
        return self.core.observation(), self._info()

    def step(self, actions: torch.Tensor):
        if not self._started:
            raise InputError(f"{type(self).__name__}.step: call reset() first")
        name = f"{type(self).__name__}.step(actions)"
        actions = self.core.check_action(actions, name)
        reward, terminated, truncated = self.core.step(actions)
        done = terminated | truncated
        final_info = self._info()
        final_obs = self.core.observation()
        self.core.begin(done)  # same-step autoreset of the ended episodes
        info = self._info()
        info.update(final_obs=final_obs, _final_obs=done, final_info=final_info, _final_info=done)
        return self.core.observation(), reward, terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> torch.Tensor:
        """Rewards (...,) float32 tensor for goal pairs (..., dof), for hindsight relabelling."""
        return reward_from_goals(self.core, achieved_goal, desired_goal, info)

    def expert_action(
        self, obs: dict | None = None, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The planner's next step for every environment, (N, dof): along each environment's
        PRM path (all unplanned environments planned in one batched call, on first use per
        episode) from the configurations in ``obs["achieved_goal"]`` (default: the current).
        ``mask`` (N,) bool: plan and act only there (zeros elsewhere)."""
        if mask is not None:
            mask = self._check_mask(mask, "expert_action(mask)")
        q = None
        if obs is not None:
            q = obs["achieved_goal"]
            if not isinstance(q, torch.Tensor) or tuple(q.shape) != (self.num_envs, self.core.dof):
                raise ShapeError(
                    f"expert_action(obs['achieved_goal']): expected a tensor of shape "
                    f"({self.num_envs}, {self.core.dof}), got {describe(q)}"
                )
            q = q.to(self.device, torch.float32)
        return self.core.expert_action(q, mask)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Frames (H, W, 3) uint8 of the first environments (at most 4)."""
        if self.render_mode != "rgb_array":
            return None
        from torchplan.envs._render import render_frame

        return tuple(render_frame(self.core, i) for i in range(min(self.num_envs, 4)))

    # ------------------------------------------------------------------ helpers
    def _info(self) -> dict[str, torch.Tensor]:
        return {
            "is_success": self.core.success.clone(),
            "_is_success": self._all,
            "collision": self.core.collision.clone(),
            "_collision": self._all,
        }

    def _check_mask(self, mask, name: str) -> torch.Tensor:
        if isinstance(mask, np.ndarray):
            mask = torch.from_numpy(mask)
        if not isinstance(mask, torch.Tensor):
            raise InputError(
                f"{name}: expected a bool tensor of shape ({self.num_envs},), got {describe(mask)}"
            )
        if tuple(mask.shape) != (self.num_envs,):
            raise ShapeError(f"{name}: expected shape ({self.num_envs},), got {describe(mask)}")
        if mask.dtype != torch.bool:
            raise DTypeError(f"{name}: expected a bool tensor, got {describe(mask)}")
        return mask.to(self.device)

    def _seeds(self, seed, name: str) -> torch.Tensor | None:
        if seed is None:
            return None
        if isinstance(seed, (list, tuple, np.ndarray)):
            seeds = [check_seed(s, f"{name}(seed[{i}])") for i, s in enumerate(seed)]
            if len(seeds) != self.num_envs:
                raise InputError(f"{name}(seed): expected {self.num_envs} seeds, got {len(seeds)}")
            return torch.tensor(seeds, dtype=torch.long, device=self.device)
        seed = check_seed(seed, f"{name}(seed)")
        if seed + self.num_envs - 1 > MAX_SEED:
            raise InputError(
                f"{name}(seed): environment i gets seed + i, so seed must be <= "
                f"{MAX_SEED - self.num_envs + 1} for {self.num_envs} environments, got {seed}"
            )
        return torch.arange(seed, seed + self.num_envs, dtype=torch.long, device=self.device)


class PandaReachVectorEnv(PlanningVectorEnv):
    """``torchplan/PandaReach-v0`` as a native batch (see :class:`PandaReachEnv`)."""

    task_name = "panda_reach"


class Maze2DVectorEnv(PlanningVectorEnv):
    """``torchplan/Maze2D-v0`` as a native batch (see :class:`Maze2DEnv`)."""

    task_name = "maze2d"


class PianoMoverVectorEnv(PlanningVectorEnv):
    """``torchplan/PianoMover-v0`` as a native batch (see :class:`PianoMoverEnv`)."""

    task_name = "piano_mover"


def _to_numpy(x):
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    if isinstance(x, dict):
        return {k: _to_numpy(v) for k, v in x.items()}
    return x


class NumpyVectorEnv(gym.vector.VectorWrapper):
    """A :class:`PlanningVectorEnv` with numpy in and out (actions (N, dof) arrays; the reset
    mask may be a numpy bool array); infos become dicts of arrays."""

    def __init__(self, env: PlanningVectorEnv) -> None:
        if not isinstance(getattr(env, "unwrapped", None), PlanningVectorEnv):
            raise InputError(
                f"NumpyVectorEnv(env): expected a PlanningVectorEnv, got {describe(env)}"
            )
        super().__init__(env)
        self._device = env.unwrapped.device

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        return _to_numpy(obs), _to_numpy(info)

    def step(self, actions):
        name = "NumpyVectorEnv.step(actions)"
        if not isinstance(actions, np.ndarray):
            raise InputError(f"{name}: expected a numpy array, got {describe(actions)}")
        if not np.issubdtype(actions.dtype, np.floating):
            raise DTypeError(f"{name}: expected a floating array, got {actions.dtype}")
        out = self.env.step(torch.as_tensor(actions, dtype=torch.float32, device=self._device))
        return tuple(_to_numpy(x) for x in out)

    def expert_action(self, obs=None, mask=None) -> np.ndarray:
        if obs is not None:
            obs = {"achieved_goal": torch.as_tensor(obs["achieved_goal"], device=self._device)}
        if mask is not None:
            mask = torch.as_tensor(np.asarray(mask), device=self._device)
        return _to_numpy(self.env.unwrapped.expert_action(obs, mask))

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray:
        return _to_numpy(self.env.unwrapped.compute_reward(achieved_goal, desired_goal, info))


def success_rate(env, policy, seed: int | None = None) -> float:
    """Share of first episodes that reach the goal: one episode per environment of ``env``.

    env: a :class:`PlanningVectorEnv` (torch) or a :class:`NumpyVectorEnv` (numpy), N
    environments = N evaluation episodes (all reset with ``seed``, environment i with seed + i);
    policy(obs, active) -> (N, dof) actions in the env's flavour, ``active`` (N,) bool marking
    the environments still in their first episode (the others' actions are ignored). Every
    episode ends by the task's step limit, so this returns after at most ``max_steps`` steps.
    """
    if not isinstance(getattr(env, "unwrapped", None), PlanningVectorEnv):
        raise InputError(f"success_rate(env): expected a PlanningVectorEnv, got {describe(env)}")
    if not callable(policy):
        raise InputError(f"success_rate(policy): expected a callable, got {describe(policy)}")
    numpy = isinstance(env, NumpyVectorEnv)
    device = env.unwrapped.device
    obs, _ = env.reset(seed=seed)
    done = torch.zeros(env.num_envs, dtype=torch.bool, device=device)
    success = torch.zeros_like(done)
    while not bool(done.all()):  # one host sync per step: the loop must decide to stop
        active = ~done
        obs, _, terminated, truncated, info = env.step(
            policy(obs, active.cpu().numpy() if numpy else active)
        )
        ended = torch.as_tensor(terminated | truncated, device=device) & active
        success |= ended & torch.as_tensor(info["final_info"]["is_success"], device=device)
        done |= ended
    return float(success.float().mean())


def to_sb3(env: PlanningVectorEnv):
    """A stable-baselines3 ``VecEnv`` over a :class:`PlanningVectorEnv` (needs the ``rl``
    extra): numpy observations, per-environment info dicts with ``terminal_observation`` and
    ``TimeLimit.truncated`` as SB3 expects, ``env_method("compute_reward", ...)`` for HER."""
    try:
        from stable_baselines3.common.vec_env import VecEnv
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ImportError("to_sb3 needs stable-baselines3: pip install 'torchplan[rl]'") from exc
    base = getattr(env, "unwrapped", None)
    if not isinstance(base, PlanningVectorEnv):
        raise InputError(f"to_sb3(env): expected a PlanningVectorEnv, got {describe(env)}")

    class SB3VecEnv(VecEnv):
        """stable-baselines3 view of a torchplan PlanningVectorEnv."""

        def __init__(self, venv: PlanningVectorEnv) -> None:
            self.venv = venv
            super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
            self._actions = None

        def reset(self):
            seeds = None if self._seeds[0] is None else [int(s) for s in self._seeds]
            obs, info = self.venv.reset(seed=seeds)
            self._reset_seeds()
            self._reset_options()
            self.reset_infos = self._split(info, None, None)
            return _to_numpy(obs)

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = torch.as_tensor(
                np.asarray(actions), dtype=torch.float32, device=self.venv.device
            )

        def step_wait(self):
            obs, reward, terminated, truncated, info = self.venv.step(self._actions)
            done = _to_numpy(terminated | truncated)
            infos = self._split(info, _to_numpy(terminated), _to_numpy(truncated))
            return _to_numpy(obs), _to_numpy(reward), done, infos

        def _split(self, info, terminated, truncated) -> list[dict]:
            success = _to_numpy(info["is_success"])
            collision = _to_numpy(info["collision"])
            out = [
                {"is_success": bool(s), "collision": bool(c)} for s, c in zip(success, collision)
            ]
            if terminated is None or "_final_obs" not in info:
                return out
            final_obs = _to_numpy(info["final_obs"])
            final_info = _to_numpy(info["final_info"])
            for i in np.nonzero(_to_numpy(info["_final_obs"]))[0]:
                out[i]["terminal_observation"] = {k: v[i] for k, v in final_obs.items()}
                out[i]["is_success"] = bool(final_info["is_success"][i])
                out[i]["collision"] = bool(final_info["collision"][i])
                out[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            return out

        def close(self) -> None:
            self.venv.close()

        def _count(self, indices) -> int:
            return len(self._get_indices(indices))

        def get_attr(self, attr_name, indices=None):
            return [getattr(self.venv, attr_name)] * self._count(indices)

        def set_attr(self, attr_name, value, indices=None) -> None:
            setattr(self.venv, attr_name, value)

        def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
            if method_name == "compute_reward":
                out = _to_numpy(self.venv.compute_reward(*method_args, **method_kwargs))
                return [out] * self._count(indices)
            method = getattr(self.venv, method_name)
            return [method(*method_args, **method_kwargs)] * self._count(indices)

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * self._count(indices)

        def get_images(self):
            frames = self.venv.render()
            return list(frames) if frames is not None else []

    return SB3VecEnv(base)
