"""The batched simulation behind every torchplan environment: N episodes as tensors on a device.

State per environment: configuration ``q``, goal, scene, clearance, step count, seed and episode
number, and (once planned) the planner's path. One step is a handful of tensor ops and one
batched clearance call for all N environments; a reset draws new scenes, starts and goals for a
subset of them, in rounds of rejection sampling (one host sync per round).

Randomness is counter-based (:func:`torchplan.planners.hash_uniform`): every number an episode
uses is a pure function of its environment's seed, its episode number (0 after a seeded reset,
+1 at each later reset) and what it is for. So environment i of a batch seeded with ``s + i``
lives exactly the episodes a single environment seeded with ``s + i`` lives, whatever the
batch size, device order or other environments do.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch

from torchplan._segments import segments
from torchplan.envs._tasks import Maze2DTask, PandaReachTask, PianoMoverTask, Task
from torchplan.errors import (
    BuildError,
    DTypeError,
    InputError,
    NonFiniteError,
    ShapeError,
    describe,
)

__all__ = ["MAX_SEED", "PATH_REJECTED", "EnvConfig", "EnvCore", "make_core"]

MAX_SEED = 2**32 - 1
# plan status of a path the planner returned but the environment's own densified check refused
PATH_REJECTED = -2
_HASH_SEED = 0x746F7263  # fixed: the per-environment seed goes into the counter
_MAX_EPISODES = 2**31
_SCENE_ATTEMPTS = 8
_SAMPLE_ROUNDS = 4
# densified path states are at most this many action steps apart (headroom for rounding)
_PATH_STEP = 0.9


@dataclass(frozen=True)
class EnvConfig:
    """Settings shared by the environments (the task's own settings are separate).

    Attributes:
        max_steps: steps before an episode is truncated (>= 1); None = the task level's default.
        reward: "dense" (minus the goal distance, minus ``collision_penalty`` after a blocked
            step) or "sparse" (-1 until the goal is reached, 0 there).
        terminate_on_collision: end the episode when a step is blocked by a collision.
        collision_penalty: dense reward lost on a blocked step (>= 0).
        planner_hint: plan a path at every reset and put its next waypoint into the
            observation (after the configuration and the clearance).
        scene_observation: append the scene's obstacles to the observation (last): the
            task's ``scene_features`` (boxes or discs as numbers, unused slots as zeros).
        substeps: states checked along each step (>= 1): the step is blocked if any of
            ``q + (j / substeps) * dq``, j = 1..substeps, collides.
        planner_samples: first-round samples of the PRM behind the expert (>= 1).
        planner_seed: seed of that PRM's samples.
        planner_time_limit: seconds per planning call (> 0).
        check_actions: raise on NaN/inf actions (a host sync per step). False: a step whose
            action is not finite is blocked, as by a collision, and no sync is needed.
        prefetch_episodes: episodes a vector environment draws ahead for each environment
            (0 or a power of two up to 1024), so that an autoreset takes prepared rows and
            needs no host sync: the draws run in one batch every ``prefetch_episodes`` steps.
            0: each step's ended episodes are drawn then (host syncs in every step). Not used
            with ``planner_hint`` (the reset plans, which syncs anyway).
        compile: run the step's tensor work through ``torch.compile`` (fused kernels on a
            GPU, after a compilation on the first step); results are the same.
    """

    max_steps: int | None = None
    reward: str = "dense"
    terminate_on_collision: bool = False
    collision_penalty: float = 0.1
    planner_hint: bool = False
    scene_observation: bool = False
    substeps: int = 1
    planner_samples: int = 1024
    planner_seed: int = 0
    planner_time_limit: float = 30.0
    check_actions: bool = True
    prefetch_episodes: int = 8
    compile: bool = False

    def __post_init__(self) -> None:
        for name in ("max_steps", "substeps", "planner_samples"):
            value = getattr(self, name)
            if value is None and name == "max_steps":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"EnvConfig({name}): expected an int >= 1, got {value!r}")
        if self.reward not in ("dense", "sparse"):
            raise InputError(
                f"EnvConfig(reward): expected 'dense' or 'sparse', got {self.reward!r}"
            )
        p = self.collision_penalty
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not p >= 0:
            raise InputError(f"EnvConfig(collision_penalty): expected a number >= 0, got {p!r}")
        t = self.planner_time_limit
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not t > 0:
            raise InputError(f"EnvConfig(planner_time_limit): expected a number > 0, got {t!r}")
        f = self.prefetch_episodes
        if isinstance(f, bool) or not isinstance(f, int) or f < 0 or f > 1024 or f & (f - 1):
            raise InputError(
                f"EnvConfig(prefetch_episodes): expected 0 or a power of two up to 1024, got {f!r}"
            )
        for name in (
            "terminate_on_collision",
            "planner_hint",
            "scene_observation",
            "check_actions",
            "compile",
        ):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"EnvConfig({name}): expected a bool, got {getattr(self, name)!r}")
        if isinstance(self.planner_seed, bool) or not isinstance(self.planner_seed, int):
            raise InputError(f"EnvConfig(planner_seed): expected an int, got {self.planner_seed!r}")


TASKS: dict[str, type[Task]] = {
    "panda_reach": PandaReachTask,
    "maze2d": Maze2DTask,
    "piano_mover": PianoMoverTask,
}
_CONFIG_FIELDS = {f.name for f in dataclasses.fields(EnvConfig)}


def make_core(
    task_name: str, num_envs: int, device: Any, kwargs: dict, owner: str, *, vector: bool = True
) -> EnvCore:
    """Split an environment's keyword arguments into :class:`EnvConfig` and task settings;
    ``vector``: the core of a vector environment (which prefetches episodes)."""
    try:
        device = torch.device(device)
    except (TypeError, RuntimeError):
        raise InputError(f"{owner}(device): expected a torch device, got {device!r}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(
            f"{owner}(device): CUDA is not available (torch.cuda.is_available() is False)"
        )
    if device.type == "cuda" and device.index is None:  # tensors report cuda:N
        device = torch.device("cuda", torch.cuda.current_device())
    task_cls = TASKS[task_name]
    kwargs = dict(kwargs)
    # Gymnasium's make_vec passes the registered step limit: an upper bound on episode length
    limit = kwargs.pop("max_episode_steps", None)
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise InputError(f"{owner}(max_episode_steps): expected an int >= 1, got {limit!r}")
    import inspect

    task_params = set(inspect.signature(task_cls.__init__).parameters) - {"self", "device"}
    unknown = set(kwargs) - _CONFIG_FIELDS - task_params
    if unknown:
        raise InputError(
            f"{owner}: unknown argument(s) {', '.join(sorted(unknown))}; known: "
            f"{', '.join(sorted(_CONFIG_FIELDS | task_params))}"
        )
    config = EnvConfig(**{k: v for k, v in kwargs.items() if k in _CONFIG_FIELDS})
    task = task_cls(device, **{k: v for k, v in kwargs.items() if k in task_params})
    core = EnvCore(task, config, num_envs, device, prefetch=vector)
    if limit is not None:
        core.max_steps = min(core.max_steps, limit)
    return core


def draw(seeds: torch.Tensor, episodes: torch.Tensor, stream: int, dims: int) -> torch.Tensor:
    """Uniforms (n, dims) in [0, 1): a pure function of (seed, episode, stream) per row."""
    from torchplan.planners import hash_uniform

    index = seeds * _MAX_EPISODES + episodes
    return hash_uniform(_HASH_SEED, index, dims, stream=stream)


class EnvCore:
    """N environments of one task, all state as tensors on ``device``."""

    def __init__(
        self,
        task: Task,
        config: EnvConfig,
        num_envs: int,
        device: torch.device,
        *,
        prefetch: bool = True,
    ):
        self.task, self.config, self.num_envs, self.device = task, config, num_envs, device
        n, dof = num_envs, task.dof
        self.dof = dof
        self.max_steps = config.max_steps or task.max_steps
        f32 = {"device": device, "dtype": torch.float32}
        self.q = torch.zeros(n, dof, **f32)
        self.goal = torch.zeros(n, dof, **f32)
        self.clear = torch.zeros(n, **f32)
        self.steps = torch.zeros(n, dtype=torch.long, device=device)
        self.seeds = torch.zeros(n, dtype=torch.long, device=device)
        self.episodes = torch.zeros(n, dtype=torch.long, device=device)
        self.success = torch.zeros(n, dtype=torch.bool, device=device)
        self.collision = torch.zeros(n, dtype=torch.bool, device=device)
        self.scenes = task.make_scenes(torch.zeros(n, task.scene_uniforms, **f32))
        self.path = torch.zeros(n, 1, dof, **f32)
        self.path_len = torch.zeros(n, dtype=torch.long, device=device)
        self.has_path = torch.zeros(n, dtype=torch.bool, device=device)
        self.planned = torch.zeros(n, dtype=torch.bool, device=device)
        self.progress = torch.zeros(n, dtype=torch.long, device=device)
        # PlanStatus code of each episode's plan (-1: not planned yet, PATH_REJECTED), and the
        # planner's seconds by phase in the last planning call
        self.plan_status = torch.full((n,), -1, dtype=torch.long, device=device)
        self.plan_timings: dict[str, float] = {}
        self._space = None
        self.obs_size = int(self.bounds()[0].shape[0])
        self._rows = torch.arange(n, device=device)
        # episodes drawn ahead: rows (N, F, ...), episode e of environment i in slot e % F
        self.prefetch = config.prefetch_episodes if prefetch and not config.planner_hint else 0
        f = max(self.prefetch, 1)
        self._next_q = torch.zeros(n, f, dof, **f32)
        self._next_goal = torch.zeros(n, f, dof, **f32)
        self._next_clear = torch.zeros(n, f, **f32)
        self._next_scenes = None
        if self.prefetch and not task.fixed_scene:
            self._next_scenes = type(self.scenes)(
                *(x.unsqueeze(1).repeat_interleave(f, 1) for x in self.scenes)
            )
        self._ahead = torch.zeros(n, dtype=torch.long, device=device)  # drawn past the current
        self._safe_steps = 0  # autoresets the prefetched rows cover for sure
        self._advance_fn = torch.compile(self._advance) if config.compile else self._advance

    # ------------------------------------------------------------------ inputs
    def check_action(self, action: Any, name: str) -> torch.Tensor:
        """(N, dof) floating actions on the device, cast to float32 and clipped to [-1, 1];
        finite (``check_actions``), or with the rows that are not left NaN (then blocked)."""
        shape = (self.num_envs, self.dof)
        if not isinstance(action, torch.Tensor):
            raise InputError(
                f"{name}: expected a torch.Tensor of shape {shape}, got {describe(action)}"
            )
        if tuple(action.shape) != shape:
            raise ShapeError(f"{name}: expected shape {shape}, got {describe(action)}")
        if not action.is_floating_point():
            raise DTypeError(
                f"{name}: expected a floating tensor of shape {shape}, got {describe(action)}"
            )
        if action.device != self.device:
            raise InputError(f"{name}: expected a tensor on {self.device}, got {describe(action)}")
        action = action.to(torch.float32)
        if not self.config.check_actions:
            finite = torch.isfinite(action).all(1, keepdim=True)
            return torch.where(finite, action.clamp(-1.0, 1.0), torch.nan)
        if not bool(torch.isfinite(action).all()):
            raise NonFiniteError(
                f"{name}: expected finite values, got NaN/inf in {describe(action)}"
            )
        return action.clamp(-1.0, 1.0)

    # ------------------------------------------------------------------ episodes
    def begin(self, mask: torch.Tensor, seeds: torch.Tensor | None = None) -> None:
        """Start new episodes where ``mask`` (N,) is True: with ``seeds`` (N,) int64 those
        environments restart their sequence at episode 0, else they take their next episode
        (prefetched, without a host sync, when the core prefetches)."""
        if seeds is None and self.prefetch:
            self._begin_prefetched(mask)
            return
        if seeds is not None:
            self.seeds = torch.where(mask, seeds.to(self.device), self.seeds)
            self.episodes = torch.where(mask, torch.zeros_like(self.episodes), self.episodes)
            self._ahead = torch.where(mask, 0, self._ahead)  # their prefetched rows are stale
        else:
            self.episodes = torch.where(mask, (self.episodes + 1) % _MAX_EPISODES, self.episodes)
        ids = torch.nonzero(mask).flatten()  # the reset's one host sync
        if ids.numel():
            self._draw_episodes(ids)
            for t in (self.steps, self.progress, self.path_len):
                t[ids] = 0
            self.plan_status[ids] = -1
            for t in (self.success, self.collision, self.planned, self.has_path):
                t[ids] = False
            if self.config.planner_hint:
                self.plan(ids)
        if self.prefetch:
            self._prefetch()

    def _begin_prefetched(self, mask: torch.Tensor) -> None:
        """Start the next episode where ``mask`` is True from the prefetched rows: fixed-shape
        selects, no host sync (except the batched draw every ``prefetch`` calls)."""
        if self._safe_steps < 1:
            self._prefetch()
        self.episodes = torch.where(mask, (self.episodes + 1) % _MAX_EPISODES, self.episodes)
        slot = self.episodes % self.prefetch
        rows, m = self._rows, mask[:, None]
        self.q = torch.where(m, self._next_q[rows, slot], self.q)
        self.goal = torch.where(m, self._next_goal[rows, slot], self.goal)
        self.clear = torch.where(mask, self._next_clear[rows, slot], self.clear)
        if self._next_scenes is not None:
            nxt = type(self.scenes)(*(x[rows, slot] for x in self._next_scenes))
            self.scenes = self.scenes.where(mask, nxt)
        self._ahead = self._ahead - mask.long()
        for t in (self.steps, self.progress, self.path_len):
            t.masked_fill_(mask, 0)
        self.plan_status.masked_fill_(mask, -1)
        for t in (self.success, self.collision, self.planned, self.has_path):
            t.masked_fill_(mask, False)
        self._safe_steps -= 1

    def _prefetch(self) -> None:
        """Draw every environment's episodes up to ``prefetch`` ahead of its current one."""
        ahead = self.prefetch
        need = ahead - self._ahead
        rows = torch.nonzero(need > 0).flatten()
        if rows.numel():
            counts = need[rows]
            owner, within = segments(counts, int(counts.sum()))
            env = rows[owner]
            episode = (self.episodes[env] + self._ahead[env] + 1 + within) % _MAX_EPISODES
            q, goal, clear, scenes = self._sample_episodes(self.seeds[env], episode)
            slot = episode % ahead
            self._next_q[env, slot] = q
            self._next_goal[env, slot] = goal
            self._next_clear[env, slot] = clear
            if self._next_scenes is not None:
                for buffer, value in zip(self._next_scenes, scenes):
                    buffer[env, slot] = value
        self._ahead = torch.full_like(self._ahead, ahead)
        self._safe_steps = ahead

    def _draw_episodes(self, ids: torch.Tensor) -> None:
        q, goal, clear, scenes = self._sample_episodes(self.seeds[ids], self.episodes[ids])
        self.q[ids], self.goal[ids], self.clear[ids] = q, goal, clear
        self.scenes = self.scenes.assign(
            torch.zeros_like(self.success).index_fill_(0, ids, True), scenes
        )

    def _sample_episodes(self, seeds: torch.Tensor, episodes: torch.Tensor):
        """Scene, start, goal and start clearance of the episodes (seed, episode) (T,) each:
        start (T, dof), goal (T, dof), clearance (T,), scenes of T rows."""
        task = self.task
        t, dof = seeds.shape[0], self.dof
        q = torch.zeros(t, dof, device=self.device)
        goal, clear = torch.zeros_like(q), torch.zeros(t, device=self.device)
        scenes = task.make_scenes(torch.zeros(t, task.scene_uniforms, device=self.device))
        pending, attempt = torch.arange(t, device=self.device), 0
        while pending.numel():
            if attempt == _SCENE_ATTEMPTS:
                raise BuildError(
                    f"{task.name}: no valid start and goal in {_SCENE_ATTEMPTS} scenes for "
                    f"{pending.numel()} environment(s) (of {t} reset); the scene "
                    "settings leave too little free space"
                )
            s, e = seeds[pending], episodes[pending]
            base = attempt * 64
            drawn = task.make_scenes(draw(s, e, base, task.scene_uniforms))
            start, start_clear, ok = self._valid(s, e, base + 1, drawn, None)
            end, _, ok_goal = self._valid(s, e, base + 17, drawn, start)
            ok &= ok_goal
            good = torch.nonzero(ok).flatten()
            done = pending[good]
            q[done], goal[done], clear[done] = start[good], end[good], start_clear[good]
            scenes = scenes.assign(
                torch.zeros(t, dtype=torch.bool, device=self.device).index_fill_(0, done, True),
                drawn.index(good),
            )
            pending, attempt = pending[~ok], attempt + 1
        return q, goal, clear, scenes

    def _valid(self, seeds, episodes, stream, scenes, start):
        """First valid candidate per row over rejection rounds: starts (start None) or goals."""
        task = self.task
        n, count, dof = seeds.shape[0], task.candidates, self.dof
        out = torch.zeros(n, dof, device=self.device)
        clear = torch.zeros(n, device=self.device)
        found = torch.zeros(n, dtype=torch.bool, device=self.device)
        rows = torch.arange(n, device=self.device)
        for r in range(_SAMPLE_ROUNDS):
            if start is None:
                cand = task.start_candidates(draw(seeds, episodes, stream + r, count * dof), count)
            else:
                u = draw(seeds, episodes, stream + r, count * (dof + 1))
                cand = task.goal_candidates(u, start, count)
            c = task.clearance(cand.reshape(n * count, dof), scenes, rows.repeat_interleave(count))
            ok = (c.view(n, count) > 0) & task.within_limits(cand)
            if start is not None:
                far = task.distance(cand, start.unsqueeze(1)) > 2 * task.goal_tolerance
                ok &= far
            first = ok.to(torch.int8).argmax(1)
            take = ok.any(1) & ~found
            out = torch.where(take[:, None], cand[rows, first], out)
            clear = torch.where(take, c.view(n, count)[rows, first], clear)
            found |= take
            if bool(found.all()):
                break
        return out, clear, found

    # ------------------------------------------------------------------ stepping
    def step(self, action: torch.Tensor):
        """Apply checked actions (N, dof); returns reward (N,) float32, terminated, truncated."""
        out = self._advance_fn(self.q, self.goal, self.clear, self.steps, self.scenes, action)
        self.q, self.clear, self.collision, self.steps, self.success = out[:5]
        return out[5:]

    def _advance(self, q, goal, clear, steps, scenes, action):
        """One step of every environment as a function of its state: the new q, clearance,
        collision, step count and success, then reward, terminated, truncated."""
        task, k = self.task, self.config.substeps
        target = task.normalize(q + action * task.step)
        if k == 1:
            near = task.clearance(target, scenes, None).unsqueeze(1)
        else:
            t = torch.arange(1, k + 1, device=self.device, dtype=torch.float32) / k
            dq = task.delta(q, target)
            states = task.normalize(q.unsqueeze(1) + t[None, :, None] * dq.unsqueeze(1))
            index = torch.arange(self.num_envs, device=self.device).repeat_interleave(k)
            near = task.clearance(states.reshape(-1, self.dof), scenes, index).view(-1, k)
        free = (near > 0).all(1)  # a NaN action (unchecked) gives NaN clearance: blocked
        if not self.config.check_actions:
            free &= ~torch.isnan(action).any(1)  # blocked whatever the kernel makes of NaN
        q = torch.where(free[:, None], target, q)
        clear = torch.where(free, near[:, -1], clear)
        collision = ~free
        steps = steps + 1
        dist = task.distance(q, goal)
        success = dist <= task.goal_tolerance
        reward = self.reward(dist, collision)
        terminated = success.clone()
        if self.config.terminate_on_collision:
            terminated |= collision
        truncated = (steps >= self.max_steps) & ~terminated
        return q, clear, collision, steps, success, reward, terminated, truncated

    def reward(self, dist: torch.Tensor, collision: torch.Tensor | None) -> torch.Tensor:
        if self.config.reward == "sparse":
            return (dist <= self.task.goal_tolerance).to(torch.float32) - 1.0
        out = -dist.to(torch.float32)
        if collision is not None and self.config.collision_penalty:
            out = out - self.config.collision_penalty * collision.to(torch.float32)
        return out

    def observation(self) -> dict[str, torch.Tensor]:
        """Batched observation: (N, obs_size), (N, dof), (N, dof) float32 tensors."""
        cap = self.task.cap
        parts = [self.q, self.clear.clamp(-cap, cap).unsqueeze(1)]
        if self.config.planner_hint:
            parts.append(self.waypoint(self.q))
        if self.config.scene_observation:
            parts.append(self.task.scene_features(self.scenes))
        return {
            "observation": torch.cat(parts, 1),
            "achieved_goal": self.q.clone(),
            "desired_goal": self.goal.clone(),
        }

    def bounds(self):
        """Lower and upper bounds of the observation vector, (obs_size,) each."""
        cap = self.task.cap
        lo, hi = self.task.lower, self.task.upper
        low = [lo, lo.new_tensor([-cap])] + ([lo] if self.config.planner_hint else [])
        high = [hi, hi.new_tensor([cap])] + ([hi] if self.config.planner_hint else [])
        if self.config.scene_observation:
            f_lo, f_hi = self.task.scene_feature_bounds()
            low.append(f_lo)
            high.append(f_hi)
        return torch.cat(low), torch.cat(high)

    # ------------------------------------------------------------------ the planner
    @property
    def space(self):
        if self._space is None:
            self._space = self.task.planning_space()
        return self._space

    def waypoint(self, q: torch.Tensor) -> torch.Tensor:
        """The path state after the one nearest to q (N, dof) (never going back along the
        path); the goal where there is no path."""
        task = self.task
        d = (task.delta(q.unsqueeze(1), self.path).abs() / task.step).amax(-1)
        idx = torch.arange(self.path.shape[1], device=self.device)
        skip = (idx >= self.path_len[:, None]) | (idx < self.progress[:, None])
        nearest = d.masked_fill(skip, math.inf).argmin(1)
        self.progress = torch.where(self.has_path, nearest, self.progress)
        nxt = torch.minimum(nearest + 1, (self.path_len - 1).clamp_min(0))
        target = self.path[torch.arange(self.num_envs, device=self.device), nxt]
        return torch.where(self.has_path[:, None], target, self.goal)

    def expert_action(
        self, q: torch.Tensor | None = None, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Actions (N, dof) that follow the planner's path one step (planned on first use);
        with ``mask`` (N,) bool only those environments are planned, the others get zeros."""
        q = self.q if q is None else q
        need = ~self.planned if mask is None else mask & ~self.planned
        self.plan(torch.nonzero(need).flatten())
        target = self.waypoint(q)
        action = (self.task.delta(q, target) / self.task.step).clamp(-1.0, 1.0)
        return action if mask is None else action * mask[:, None]

    def plan(self, ids: torch.Tensor) -> None:
        """Plan paths from the current configurations to the goals of environments ``ids``."""
        ids = ids[~self.planned[ids]]
        if ids.numel() == 0:
            return
        scenes = self.scenes.index(ids)
        path, length, ok, status = self.plan_paths(
            self.q[ids], self.goal[ids], scenes, with_status=True
        )
        width = max(self.path.shape[1], path.shape[1])
        if width > self.path.shape[1]:
            pad = self.path[:, -1:].expand(-1, width - self.path.shape[1], -1)
            self.path = torch.cat([self.path, pad], 1)
        if path.shape[1] < width:
            path = torch.cat([path, path[:, -1:].expand(-1, width - path.shape[1], -1)], 1)
        self.path[ids] = path
        self.path_len[ids] = length
        self.has_path[ids] = ok
        self.plan_status[ids] = status
        self.progress[ids] = 0
        self.planned[ids] = True

    def plan_paths(
        self, starts: torch.Tensor, goals: torch.Tensor, scenes, with_status: bool = False
    ):
        """Paths (P, L, dof) padded with the goal, lengths (P,), success (P,) for P problems,
        densified so that consecutive states are one action step apart at most and checked by
        the environment's own clearance. The straight line is tried first, a PRM for the rest.
        With ``with_status``, also (P,) int64 PlanStatus codes (0 for a free straight line;
        PATH_REJECTED). The PRM's seconds by phase (empty when it did not run) go to
        ``plan_timings``."""
        p = starts.shape[0]
        ends = torch.stack([starts, goals], 1)
        path, length = self._densify(ends, torch.full((p,), 2, device=self.device))
        ok = self._path_free(path, scenes)
        status = torch.zeros(p, dtype=torch.long, device=self.device)
        rest = torch.nonzero(~ok).flatten()
        self.plan_timings = {}
        if rest.numel():
            result = self._prm(starts[rest], goals[rest], scenes.index(rest))
            dense, dense_len = self._densify(result.path.to(torch.float32), result.lengths)
            good = result.success.to(self.device) & self._path_free(dense, scenes.index(rest))
            width = max(path.shape[1], dense.shape[1])
            path, dense = _pad_to(path, width), _pad_to(dense, width)
            keep = good[:, None, None]
            path[rest] = torch.where(keep, dense, path[rest])
            length[rest] = torch.where(good, dense_len, length[rest])
            ok[rest] = good
            planned = result.status.to(self.device)
            status[rest] = torch.where(good, 0, torch.where(planned == 0, PATH_REJECTED, planned))
            self.plan_timings = dict(result.timings)
        return (path, length, ok, status) if with_status else (path, length, ok)

    def _prm(self, starts, goals, scenes):
        from torchplan.planners import PRMConfig, plan_batch

        task, p = self.task, starts.shape[0]
        chunk = 16384

        def validity(q: torch.Tensor) -> torch.Tensor:  # (P, M, dof) -> (P, M)
            m = q.shape[1]
            flat = q.reshape(-1, self.dof)
            index = torch.arange(p, device=q.device).repeat_interleave(m)
            out = [
                task.clearance(flat[i : i + chunk], scenes, index[i : i + chunk]) > 0
                for i in range(0, flat.shape[0], chunk)
            ]
            free = torch.cat(out) if out else flat.new_zeros(0, dtype=torch.bool)
            return free.view(p, m) & task.within_limits(q)

        config = PRMConfig(
            num_samples=self.config.planner_samples,
            seed=self.config.planner_seed,
            max_samples=4 * self.config.planner_samples,
            batch_size=max(256, 32768 // p),
            time_limit=self.config.planner_time_limit,
        )
        return plan_batch(validity, starts, goals, space=self.space, config=config)

    def _densify(self, waypoints: torch.Tensor, lengths: torch.Tensor):
        """Waypoints (P, L, dof) with lengths (P,) -> states at most _PATH_STEP action steps
        apart along the space's own interpolation, (P, L', dof) padded with the last state."""
        task = self.task
        p, num, dof = waypoints.shape
        lengths = lengths.to(self.device).clamp_min(1)
        if num == 1:
            return waypoints.clone(), lengths
        a, b = waypoints[:, :-1], waypoints[:, 1:]
        span = (task.delta(a, b).abs() / task.step).amax(-1)  # (P, L - 1)
        real = torch.arange(num - 1, device=self.device) < (lengths - 1)[:, None]
        pieces = torch.where(real, torch.ceil(span / _PATH_STEP).clamp_min(1), 0).long()
        total = pieces.sum(1) + 1
        width = int(total.max())
        flat_pieces = pieces.reshape(-1)
        count = int(flat_pieces.sum())
        seg, j = segments(flat_pieces, count)
        t = j.to(torch.float32) / flat_pieces[seg].to(torch.float32)
        states = self.space.interpolate(a.reshape(-1, dof)[seg], b.reshape(-1, dof)[seg], t)
        row = seg // (num - 1)
        start_of_row = torch.cumsum(pieces.sum(1), 0) - pieces.sum(1)
        pos = torch.arange(count, device=self.device) - start_of_row[row]  # slot in its row
        last = waypoints[torch.arange(p, device=self.device), lengths - 1]
        out = last.unsqueeze(1).expand(p, width, dof).clone()
        out[row, pos] = states.to(out.dtype)
        return out, total

    def _path_free(self, path: torch.Tensor, scenes) -> torch.Tensor:
        """(P,) whether every state of each path is valid and one action step from the next."""
        task = self.task
        p, width, dof = path.shape
        index = torch.arange(p, device=self.device).repeat_interleave(width)
        flat = path.reshape(-1, dof)
        clear = torch.cat(
            [
                task.clearance(flat[i : i + 16384], scenes, index[i : i + 16384])
                for i in range(0, flat.shape[0], 16384)
            ]
        )
        free = ((clear > 0) & task.within_limits(flat)).view(p, width).all(1)
        if width > 1:
            jump = (task.delta(path[:, :-1], path[:, 1:]).abs() / task.step).amax(-1)
            free &= (jump <= 1.0 + 1e-4).all(1)
        return free


def _pad_to(path: torch.Tensor, width: int) -> torch.Tensor:
    if path.shape[1] >= width:
        return path.clone()
    return torch.cat([path, path[:, -1:].expand(-1, width - path.shape[1], -1)], 1)
