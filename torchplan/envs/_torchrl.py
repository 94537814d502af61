"""The native batch as a TorchRL environment: TensorDicts in and out, on the env's device.

:class:`TorchRLEnv` wraps a :class:`~torchplan.envs.PlanningVectorEnv` of N environments as a
TorchRL ``EnvBase`` of batch size (N,). Keys: ``observation`` (N, obs_size), ``achieved_goal``,
``desired_goal`` (N, dof) float32, ``is_success`` and ``collision`` (N, 1) bool; ``action``
(N, dof) in [-1, 1]; ``reward`` (N, 1); ``done``, ``terminated``, ``truncated`` (N, 1) bool.

TorchRL resets ended episodes itself (a ``_reset`` mask), while the batch resets them in the
step that ends them: a step returns the ended episodes' last observations, and the next reset
of those environments returns the first observations of their new episodes (already drawn)
without drawing again, so environment i still lives exactly the episodes of its seed.
Needs the ``torchrl`` extra (torchrl, tensordict).
"""

from __future__ import annotations

import torch

try:
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase
except ImportError as exc:  # pragma: no cover - depends on the installation
    raise ImportError(
        "TorchRLEnv needs torchrl and tensordict: pip install 'torchplan[torchrl]'"
    ) from exc

from torchplan.envs._vector import PlanningVectorEnv
from torchplan.errors import InputError, describe

__all__ = ["TorchRLEnv"]

_OBS_KEYS = ("observation", "achieved_goal", "desired_goal")
_FLAG_KEYS = ("is_success", "collision")


class TorchRLEnv(EnvBase):
    """A TorchRL ``EnvBase`` over a :class:`PlanningVectorEnv` (or a wrapper of one).

    ``TorchRLEnv(gymnasium.make_vec("torchplan/Maze2D-v0", num_envs=64, device="cuda"))``;
    ``env.set_seed(s)`` seeds environment i with ``s + i`` at the next full reset.
    """

    def __init__(self, env: PlanningVectorEnv) -> None:
        base = getattr(env, "unwrapped", None)
        if not isinstance(base, PlanningVectorEnv):
            raise InputError(f"TorchRLEnv(env): expected a PlanningVectorEnv, got {describe(env)}")
        n, device = base.num_envs, base.device
        super().__init__(device=device, batch_size=torch.Size([n]))
        self.venv = base
        core = base.core
        low, high = core.bounds()
        q_lo, q_hi = core.task.lower, core.task.upper
        f32 = torch.float32

        def box(lo: torch.Tensor, hi: torch.Tensor) -> Bounded:
            lo, hi = lo.to(device, f32).expand(n, -1), hi.to(device, f32).expand(n, -1)
            return Bounded(lo, hi, shape=lo.shape, dtype=f32, device=device)

        def flag() -> Categorical:
            return Categorical(2, shape=(n, 1), dtype=torch.bool, device=device)

        self.observation_spec = Composite(
            observation=box(low, high),
            achieved_goal=box(q_lo, q_hi),
            desired_goal=box(q_lo, q_hi),
            is_success=flag(),
            collision=flag(),
            shape=(n,),
            device=device,
        )
        one = torch.ones(n, core.dof, device=device)
        self.action_spec = Bounded(-one, one, shape=(n, core.dof), dtype=f32, device=device)
        self.reward_spec = Unbounded(shape=(n, 1), dtype=f32, device=device)
        self.done_spec = Composite(
            done=flag(), terminated=flag(), truncated=flag(), shape=(n,), device=device
        )
        self._seed: int | None = None
        self._started = False
        self._ended = torch.zeros(n, dtype=torch.bool, device=device)
        self._current: TensorDict | None = None  # observations after the last step's autoreset

    def _pack(self, obs: dict, flags: dict) -> TensorDict:
        data = {k: obs[k] for k in _OBS_KEYS}
        data.update({k: flags[k].reshape(-1, 1) for k in _FLAG_KEYS})
        return TensorDict(data, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None:
            mask = mask.reshape(-1).to(self.device, torch.bool)
        if not self._started or mask is None:
            obs, info = self.venv.reset(seed=self._seed)
            self._seed, self._started = None, True
            self._ended.zero_()
            return self._pack(obs, info)
        need = mask & ~self._ended  # ended environments are already in their new episode
        self._ended &= ~mask
        if bool(need.any()):  # one host sync per reset
            obs, info = self.venv.reset(options={"reset_mask": need})
            return self._pack(obs, info)
        if self._current is None:  # a partial reset resetting nothing, before any step
            raise RuntimeError("reset: no observations to return before the first step")
        return self._current.clone()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").to(self.device)
        obs, reward, terminated, truncated, info = self.venv.step(action)
        done = terminated | truncated
        self._current = self._pack(obs, info)
        self._ended |= done
        final_obs, final_info = info["final_obs"], info["final_info"]
        last = {k: torch.where(done[:, None], final_obs[k], obs[k]) for k in _OBS_KEYS}
        flags = {k: torch.where(done, final_info[k], info[k]) for k in _FLAG_KEYS}
        out = self._pack(last, flags)
        out.set("reward", reward.reshape(-1, 1))
        out.set("done", done.reshape(-1, 1))
        out.set("terminated", terminated.reshape(-1, 1))
        out.set("truncated", truncated.reshape(-1, 1))
        return out

    def _set_seed(self, seed: int | None) -> None:
        self._seed = None if seed is None else int(seed)
