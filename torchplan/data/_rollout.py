"""Expert episodes from the native batch: one episode per environment, planned in one call.

A batch of N environments is reset with N seeds (environment i with ``seeds[i]``, so each
episode is episode 0 of its seed, the one a single environment reset with that seed lives);
the environment's own planner plans all N paths in one batched call (the first
``expert_action``), then every environment follows its path with the expert until its episode
ends. Observations and actions are the environment's own; the scene, start, goal, path, plan
status and timings of each episode go into its metadata. A failed plan is recorded like any
other episode: the expert then heads straight for the goal and the episode ends by truncation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from torchplan.envs import PATH_REJECTED
from torchplan.planners import PlanStatus

__all__ = ["EpisodeRecord", "expert_episodes", "status_name"]


def status_name(code: int) -> str:
    """The name of a plan status code: a :class:`PlanStatus` name, ``PATH_REJECTED`` (the
    planner's path failed the environment's own step check) or ``NOT_PLANNED``."""
    if code == PATH_REJECTED:
        return "PATH_REJECTED"
    if code < 0:
        return "NOT_PLANNED"
    return PlanStatus(code).name


@dataclass
class EpisodeRecord:
    """One episode as Minari stores it, T steps.

    Attributes:
        seed: the environment seed the episode was reset with.
        observations: dict of (T + 1, ...) float32 arrays (the env's observation keys).
        actions: (T, dof) float32.
        rewards: (T,) float32; terminations, truncations: (T,) bool.
        infos: ``is_success``, ``collision``: (T + 1,) bool (the reset's info first).
        metadata: flat ``"group/name"`` keys to numbers, strings and arrays (see
            :func:`expert_episodes`).
        batch: seconds of the batch the episode was made in: ``plan`` (the batched planning
            call), ``rollout``, ``size`` (episodes), ``prm_<phase>`` (the PRM's phases).
    """

    seed: int
    observations: dict[str, np.ndarray]
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    infos: dict[str, np.ndarray]
    metadata: dict = field(default_factory=dict)
    batch: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.rewards.shape[0])


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _numpy(x: torch.Tensor) -> np.ndarray:
    """A copy on the host: the environment's state tensors change in place at autoreset."""
    return x.detach().to("cpu", copy=True).numpy()


def expert_episodes(venv, seeds: list[int]) -> list[EpisodeRecord]:
    """Run one expert episode in each environment of ``venv`` (a PlanningVectorEnv, N
    environments) reset with ``seeds`` (N ints); returns N records in seed order.

    Metadata keys (few, since each is an HDF5 attribute to write): ``scene/<field>`` (the
    scene's tensors: ``yaw`` and ``boxes`` (K, 6) as (cx, cy, cz, hx, hy, hz) for box scenes,
    ``discs`` (K, 3) as (x, y, r) for disc scenes), ``start``, ``goal`` (dof,), ``plan/path``
    (L, dof) (the densified path the expert follows; the start alone on failure),
    ``plan/status`` (code; 0 = solved), ``plan/status_name``, ``timing/plan`` and
    ``timing/rollout`` (the episode's share of the batched planning call and of the batch's
    rollout, seconds), ``success`` (the episode reached its goal). The batch's own timings
    (whole calls, the PRM's phases) are in :attr:`EpisodeRecord.batch` of every record.
    """
    base = venv.unwrapped
    core, device, n = base.core, base.device, base.num_envs
    obs, info = venv.reset(seed=list(seeds))
    scene = {name: _numpy(value) for name, value in core.scenes._asdict().items()}
    start, goal = _numpy(obs["achieved_goal"]), _numpy(obs["desired_goal"])
    _sync(device)
    t0 = time.perf_counter()
    base.expert_action(obs)  # plans all N environments in one batched call
    _sync(device)
    plan_s = time.perf_counter() - t0
    path, path_len = _numpy(core.path), _numpy(core.path_len)
    status, prm_timings = _numpy(core.plan_status), dict(core.plan_timings)

    active = torch.ones(n, dtype=torch.bool, device=device)
    frames = {k: [v] for k, v in obs.items()}
    success, collision = [info["is_success"]], [info["collision"]]
    actions, rewards, terms, truncs, alive = [], [], [], [], []
    t0 = time.perf_counter()
    # the core's own step, as the vector env's, without its autoreset: an ended episode's
    # environment idles (zero actions, masked out below) instead of drawing a next episode
    while bool(active.any()):  # one host sync per step: the loop must decide to stop
        action = core.check_action(base.expert_action(obs, mask=active), "expert action")
        reward, terminated, truncated = core.step(action)
        obs = core.observation()
        for k in frames:
            frames[k].append(obs[k])
        success.append(core.success.clone())
        collision.append(core.collision.clone())
        actions.append(action)
        rewards.append(reward)
        terms.append(terminated)
        truncs.append(truncated)
        alive.append(active.clone())
        active &= ~(terminated | truncated)
    _sync(device)
    rollout_s = time.perf_counter() - t0

    steps = _numpy(torch.stack(alive).sum(0))  # (N,) steps of each episode
    frames_np = {k: _numpy(torch.stack(v, 1)) for k, v in frames.items()}  # (N, T + 1, ...)
    success_np, collision_np = _numpy(torch.stack(success, 1)), _numpy(torch.stack(collision, 1))
    actions_np = _numpy(torch.stack(actions, 1))
    rewards_np, terms_np = _numpy(torch.stack(rewards, 1)), _numpy(torch.stack(terms, 1))
    truncs_np = _numpy(torch.stack(truncs, 1))
    batch = {"plan": plan_s, "rollout": rollout_s, "size": n}
    batch.update({f"prm_{k}": float(v) for k, v in prm_timings.items()})
    records = []
    for i in range(n):  # the per-episode split: episodes have their own lengths
        t, code = int(steps[i]), int(status[i])
        meta = {f"scene/{k}": v[i] for k, v in scene.items()}
        meta.update(
            {
                "start": start[i],
                "goal": goal[i],
                "plan/path": path[i, : int(path_len[i])] if code == 0 else start[i][None],
                "plan/status": code,
                "plan/status_name": status_name(code),
                "timing/plan": plan_s / n,
                "timing/rollout": rollout_s / n,
                "success": bool(success_np[i, t]),
            }
        )
        records.append(
            EpisodeRecord(
                seed=int(seeds[i]),
                observations={k: v[i, : t + 1] for k, v in frames_np.items()},
                actions=actions_np[i, :t],
                rewards=rewards_np[i, :t],
                terminations=terms_np[i, :t],
                truncations=truncs_np[i, :t],
                infos={"is_success": success_np[i, : t + 1], "collision": collision_np[i, : t + 1]},
                metadata=meta,
                batch=batch,
            )
        )
    return records
