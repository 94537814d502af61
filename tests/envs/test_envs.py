"""The registered environments: Gymnasium's and SB3's checkers, determinism, the native batch
against SyncVectorEnv, autoreset and partial reset, adapters, the planner, bad input."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import torchplan.envs  # noqa: F401  (registers the environments)
from torchplan.envs import (
    ENV_IDS,
    NumpyVectorEnv,
    PlannerActionWrapper,
    PlanningEnv,
    PlanningVectorEnv,
    success_rate,
    to_sb3,
)
from torchplan.errors import DTypeError, InputError, NonFiniteError, ShapeError

FAST = {"torchplan/PandaReach-v0": {}, "torchplan/Maze2D-v0": {}, "torchplan/PianoMover-v0": {}}


def _rollout(env, seed: int, steps: int):
    obs, _ = env.reset(seed=seed)
    out = [obs["observation"].copy()]
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(
            rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        )
        out.append(np.concatenate([obs["observation"], [reward, terminated, truncated]]))
        if terminated or truncated:
            obs, _ = env.reset()
            out.append(obs["observation"].copy())
    return out


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_registered_env_passes_checkers_and_is_deterministic(env_id):
    # gymnasium's checker, its render check too where a frame is cheap (the Panda's takes ~10 s
    # over the checker's renders; test_observations_inside_their_spaces renders it once)
    panda = env_id == "torchplan/PandaReach-v0"
    env = gym.make(env_id, max_steps=8, render_mode=None if panda else "rgb_array")
    assert isinstance(env.unwrapped, PlanningEnv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=panda)
    assert not caught, [str(w.message) for w in caught]
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3.check_env(gym.make(env_id).unwrapped, warn=True)
    assert not [w for w in caught if "stable_baselines3" in w.filename], caught
    a = _rollout(gym.make(env_id, max_steps=8), seed=3, steps=20)
    b = _rollout(gym.make(env_id, max_steps=8), seed=3, steps=20)
    c = _rollout(gym.make(env_id, max_steps=8), seed=4, steps=20)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_observations_inside_their_spaces(env_id):
    env = gym.make(
        env_id, planner_hint=True, scene_observation=True, render_mode="rgb_array", max_steps=5
    )
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert info == {"is_success": False, "collision": False}
    for _ in range(6):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
        assert set(info) == {"is_success", "collision"}
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 5  # something was drawn


def _step_both(env_id, num_envs, steps, **kwargs):
    native = gym.make_vec(env_id, num_envs=num_envs, **kwargs)
    synced = gym.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
        **kwargs,
    )
    o1, _ = native.reset(seed=10)
    o2, _ = synced.reset(seed=10)
    yield o1, o2, None, None
    rng = np.random.default_rng(0)
    for _ in range(steps):
        a = rng.uniform(-1, 1, synced.action_space.shape).astype(np.float32)
        yield native.step(torch.as_tensor(a)), synced.step(a), native, synced


@pytest.mark.parametrize("env_id", ["torchplan/Maze2D-v0", "torchplan/PandaReach-v0"])
def test_native_batch_equals_sync_vector_env(env_id):
    """Environment i of the native batch lives the episodes of a single env seeded 10 + i,
    through same-step autoresets (max_steps=4 forces many)."""
    ended = 0
    for k, (a, b, native, _) in enumerate(_step_both(env_id, 5, 14, max_steps=4)):
        if k == 0:
            for key in a:
                np.testing.assert_allclose(a[key].numpy(), b[key], atol=1e-5)
            continue
        obs1, r1, te1, tr1, i1 = a
        obs2, r2, te2, tr2, i2 = b
        for key in obs1:
            np.testing.assert_allclose(obs1[key].numpy(), obs2[key], atol=1e-5)
        np.testing.assert_allclose(r1.numpy(), r2, atol=1e-5)
        assert np.array_equal(te1.numpy(), te2) and np.array_equal(tr1.numpy(), tr2)
        done = (te1 | tr1).numpy()
        assert np.array_equal(i1["_final_obs"].numpy(), done)
        assert np.array_equal(i1["_final_info"].numpy(), done)
        if done.any():
            ended += int(done.sum())
            assert np.array_equal(i2["_final_obs"], done)
            for i in np.nonzero(done)[0]:
                for key in obs1:
                    np.testing.assert_allclose(
                        i1["final_obs"][key][i].numpy(), i2["final_obs"][i][key], atol=1e-5
                    )
                assert bool(i1["final_info"]["is_success"][i]) == bool(
                    i2["final_info"]["is_success"][i]
                )
            # the returned observation opens the next episode: step counters restarted
            assert bool((native.unwrapped.core.steps[torch.as_tensor(done)] == 0).all())
    assert ended >= 10


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_vec_gives_the_native_batch(env_id):
    env = gym.make_vec(env_id, num_envs=3, device="cpu")
    assert isinstance(env, PlanningVectorEnv) and env.num_envs == 3
    assert env.metadata["autoreset_mode"] is gym.vector.AutoresetMode.SAME_STEP
    obs, _ = env.reset(seed=0)
    assert all(v.shape[0] == 3 and v.dtype == torch.float32 for v in obs.values())
    assert env.observation_space.contains({k: v.numpy() for k, v in obs.items()})


def test_episode_options_scenes_and_collision_termination(shared):
    # PandaReach draws a new scene every episode (the scene observation changes)
    env = gym.make("torchplan/PandaReach-v0", scene_observation=True)
    first = env.reset(seed=0)[0]["observation"]
    second = env.reset()[0]["observation"]
    assert first.shape == second.shape and not np.array_equal(first[8:], second[8:])
    # Maze2D with discs from a file keeps them in every episode
    path = shared / "data" / "ompl2d" / "circle_obstacles.txt"
    maze = gym.make("torchplan/Maze2D-v0", obstacles=path, scene_observation=True).unwrapped
    a, b = maze.reset(seed=0)[0]["observation"], maze.reset(seed=1)[0]["observation"]
    np.testing.assert_array_equal(a[3:], b[3:])
    assert not np.array_equal(a[:2], b[:2])
    # terminate_on_collision ends the episode at the first blocked step (seed 4 at level 2:
    # the straight line to the goal runs into a disc at once)
    for terminate in (False, True):
        maze = gym.make(
            "torchplan/Maze2D-v0", level=2, terminate_on_collision=terminate, max_steps=50
        )
        maze.reset(seed=4)
        for _ in range(50):
            q, goal = maze.unwrapped.core.q[0], maze.unwrapped.core.goal[0]
            toward = (goal - q).numpy()  # straight at the goal, through whatever is between
            action = (toward / (np.abs(toward).max() + 1e-9)).astype(np.float32)
            _, _, terminated, truncated, info = maze.step(action)
            if info["collision"] or terminated or truncated:
                break
        assert info["collision"] and not info["is_success"] and not truncated
        assert terminated is terminate


def test_success_rate_scores_first_episodes():
    env = gym.make_vec("torchplan/Maze2D-v0", num_envs=6, level=0)
    expert = success_rate(env, lambda obs, active: env.expert_action(obs, mask=active), seed=0)
    idle = success_rate(env, lambda obs, active: torch.zeros(6, 2), seed=0)
    assert expert == 1.0 and idle == 0.0  # standing still never reaches a goal
    np_env = NumpyVectorEnv(gym.make_vec("torchplan/Maze2D-v0", num_envs=4, level=0))
    seen = []

    def expert_np(obs, active):
        seen.append(active)
        return np_env.expert_action(obs, mask=active)

    assert success_rate(np_env, expert_np, seed=0) == 1.0
    assert all(isinstance(m, np.ndarray) and m.dtype == bool for m in seen)
    with pytest.raises(InputError, match="env"):
        success_rate(gym.make("torchplan/Maze2D-v0"), expert_np)
    with pytest.raises(InputError, match="policy"):
        success_rate(env, None)


def test_make_vec_metadata_and_partial_reset():
    env = gym.make_vec("torchplan/Maze2D-v0", num_envs=6, device="cpu")
    assert isinstance(env.unwrapped, PlanningVectorEnv)
    assert env.metadata["autoreset_mode"] is gym.vector.AutoresetMode.SAME_STEP
    obs, info = env.reset(seed=0)
    assert obs["observation"].shape == (6, 3) and obs["observation"].dtype == torch.float32
    assert info["is_success"].dtype == torch.bool and info["_is_success"].all()
    for _ in range(3):
        obs, *_ = env.step(torch.full((6, 2), 0.5))
    before = {k: v.clone() for k, v in obs.items()}
    core = env.unwrapped.core
    episodes = core.episodes.clone()
    mask = torch.tensor([True, False, True, False, False, False])
    obs2, _ = env.reset(options={"reset_mask": mask})
    for k in obs2:
        assert torch.equal(obs2[k][~mask], before[k][~mask])  # untouched
    assert bool((core.steps[mask] == 0).all()) and bool((core.steps[~mask] == 3).all())
    assert torch.equal(core.episodes[mask], episodes[mask] + 1)
    # a seeded partial reset: env 2 with seed 7 + 2 equals a fresh single env seeded 9
    obs3, _ = env.reset(seed=7, options={"reset_mask": mask})
    single = gym.make("torchplan/Maze2D-v0")
    o, _ = single.reset(seed=9)
    np.testing.assert_allclose(obs3["observation"][2].numpy(), o["observation"], atol=1e-6)
    # seeds as a list
    obs4, _ = env.reset(seed=[9, 1, 2, 3, 4, 5])
    np.testing.assert_allclose(obs4["observation"][0].numpy(), o["observation"], atol=1e-6)


def test_reproducible_vector_rollouts():
    def run(seed):
        env = gym.make_vec("torchplan/PianoMover-v0", num_envs=4, max_steps=6)
        obs, _ = env.reset(seed=seed)
        gen = torch.Generator().manual_seed(1)
        trace = [obs["observation"]]
        for _ in range(10):
            obs, r, *_ = env.step(torch.rand(4, 6, generator=gen) * 2 - 1)
            trace += [obs["observation"], r]
        return torch.cat([t.reshape(-1) for t in trace])

    assert torch.equal(run(5), run(5))
    assert not torch.equal(run(5), run(6))


def test_numpy_and_sb3_adapters():
    venv = gym.make_vec("torchplan/Maze2D-v0", num_envs=4, max_steps=3)
    np_env = NumpyVectorEnv(venv)
    obs, info = np_env.reset(seed=0)
    assert isinstance(obs["observation"], np.ndarray) and obs["observation"].shape == (4, 3)
    obs, reward, terminated, truncated, info = np_env.step(np.zeros((4, 2), np.float32))
    assert reward.dtype == np.float32 and terminated.dtype == bool and truncated.dtype == bool
    assert isinstance(info["_final_obs"], np.ndarray)
    assert isinstance(np_env.expert_action(obs), np.ndarray)
    np_env.reset(options={"reset_mask": np.array([True, False, False, True])})
    with pytest.raises(DTypeError):
        np_env.step(np.zeros((4, 2), np.int64))

    pytest.importorskip("stable_baselines3")
    sb3 = to_sb3(gym.make_vec("torchplan/Maze2D-v0", num_envs=4, max_steps=3))
    sb3.seed(3)
    first = sb3.reset()
    assert first["observation"].shape == (4, 3)
    sb3.seed(3)
    assert np.array_equal(sb3.reset()["observation"], first["observation"])
    for _ in range(3):
        obs, rewards, dones, infos = sb3.step(np.zeros((4, 2), np.float32))
        assert rewards.shape == (4,) and dones.dtype == bool and len(infos) == 4
    assert dones.all()  # truncated at max_steps = 3
    for info in infos:
        assert info["TimeLimit.truncated"] and "terminal_observation" in info
        assert info["terminal_observation"]["observation"].shape == (3,)
    # what HER calls for relabelling
    a, d = obs["achieved_goal"], obs["desired_goal"]
    (rel,) = sb3.env_method("compute_reward", a, d, infos, indices=[0])
    assert rel.shape == (4,) and np.allclose(rel, -np.linalg.norm(a - d, axis=1), atol=1e-5)


def test_compute_reward_vectorised_and_sparse():
    env = gym.make("torchplan/Maze2D-v0", reward="sparse").unwrapped
    obs, _ = env.reset(seed=0)
    g = obs["desired_goal"]
    assert env.compute_reward(g, g, {}) == 0.0
    assert env.compute_reward(obs["achieved_goal"], g, {}) == -1.0
    batch = np.stack([g, obs["achieved_goal"], g])
    np.testing.assert_array_equal(
        env.compute_reward(batch, np.stack([g] * 3), [{}] * 3), [0, -1, 0]
    )
    dense = gym.make("torchplan/Maze2D-v0", collision_penalty=0.5).unwrapped
    dense.reset(seed=0)
    r = dense.compute_reward(batch, np.stack([g] * 3), {"collision": np.array([0, 1, 1], bool)})
    np.testing.assert_allclose(r[[0, 2]], [0.0, -0.5], atol=1e-6)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_expert_reaches_goals(env_id):
    env = gym.make_vec(env_id, num_envs=8, level=0)
    env.reset(seed=0)
    core = env.unwrapped.core
    reached = torch.zeros(8, dtype=torch.bool)
    done_once = torch.zeros(8, dtype=torch.bool)
    for _ in range(core.max_steps):
        _, _, terminated, truncated, info = env.step(env.unwrapped.expert_action())
        first = ~done_once & (terminated | truncated)
        reached |= first & info["final_info"]["is_success"]
        done_once |= terminated | truncated
        if bool(done_once.all()):
            break
    assert bool(reached.all()), reached


def test_planner_hint_is_the_expert_target():
    env = gym.make("torchplan/PandaReach-v0", planner_hint=True, level=0)
    obs, _ = env.reset(seed=1)
    q, hint = obs["observation"][:7], obs["observation"][8:]
    path = env.unwrapped.planned_path
    assert path is not None and path.shape[1] == 7
    np.testing.assert_allclose(hint, path[1], atol=1e-6)
    step = env.unwrapped.core.task.step.numpy()
    np.testing.assert_allclose(
        env.unwrapped.expert_action(), np.clip((hint - q) / step, -1, 1), atol=1e-5
    )


def test_planner_action_wrapper():
    env = PlannerActionWrapper(gym.make("torchplan/Maze2D-v0", level=0), threshold=0.5)
    env.reset(seed=2)
    q0 = env.unwrapped.core.q.clone()
    _, _, _, _, info = env.step(np.array([0.25, 0.0], np.float32))
    assert info["planner_steps"] == 0
    moved = env.unwrapped.core.q - q0
    step = env.unwrapped.core.task.step
    if not info["collision"]:
        torch.testing.assert_close(moved[0], torch.stack([0.5 * step[0], 0 * step[1]]))
    *_, info = env.step(np.array([0.0, 1.0], np.float32))
    assert info["planner_failed"] or info["planner_steps"] >= 1
    with pytest.raises(InputError, match="threshold"):
        PlannerActionWrapper(gym.make("torchplan/Maze2D-v0"), threshold=0.0)


def test_bad_input():
    env = gym.make("torchplan/Maze2D-v0").unwrapped
    with pytest.raises(InputError, match="reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    with pytest.raises(ShapeError, match=r"\(2,\)"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(DTypeError, match="floating"):
        env.step(np.zeros(2, np.int64))
    with pytest.raises(NonFiniteError, match="finite"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(InputError, match="options"):
        env.reset(options={"reset_mask": True})
    for seed in (-1, 2**32, 1.5, "0", True):
        with pytest.raises(InputError, match="seed"):
            env.reset(seed=seed)
    with pytest.raises(InputError, match="unknown argument"):
        gym.make("torchplan/Maze2D-v0", levle=1)
    with pytest.raises(InputError, match="level"):
        gym.make("torchplan/Maze2D-v0", level=7)
    with pytest.raises(InputError, match="reward"):
        gym.make("torchplan/Maze2D-v0", reward="shaped")

    venv = gym.make_vec("torchplan/Maze2D-v0", num_envs=3)
    venv.reset(seed=0)
    with pytest.raises(InputError, match=r"torch\.Tensor"):
        venv.step(np.zeros((3, 2), np.float32))
    with pytest.raises(ShapeError):
        venv.step(torch.zeros(2, 2))
    with pytest.raises(DTypeError):
        venv.step(torch.zeros(3, 2, dtype=torch.long))
    with pytest.raises(NonFiniteError):
        venv.step(torch.full((3, 2), float("inf")))
    with pytest.raises(InputError, match="unknown option"):
        venv.reset(options={"mask": torch.ones(3, dtype=torch.bool)})
    with pytest.raises(ShapeError):
        venv.reset(options={"reset_mask": torch.ones(4, dtype=torch.bool)})
    with pytest.raises(DTypeError):
        venv.reset(options={"reset_mask": torch.ones(3)})
    with pytest.raises(InputError, match="seed"):
        venv.reset(seed=2**32 - 2)  # env 2 would get 2**32
    with pytest.raises(InputError, match="3 seeds"):
        venv.reset(seed=[1, 2])
    with pytest.raises(InputError, match="num_envs"):
        gym.make_vec("torchplan/Maze2D-v0", num_envs=0)


def test_expert_action_mask_plans_only_there():
    env = gym.make_vec("torchplan/Maze2D-v0", num_envs=4)
    env.reset(seed=0)
    mask = torch.tensor([True, False, True, False])
    action = env.unwrapped.expert_action(mask=mask)
    core = env.unwrapped.core
    assert torch.equal(core.planned, mask)
    assert bool((action[~mask] == 0).all()) and bool((action[mask].abs() > 0).any())
    with pytest.raises(ShapeError):
        env.unwrapped.expert_action(mask=torch.ones(3, dtype=torch.bool))


@pytest.mark.parametrize("env_id", ["torchplan/PandaReach-v0", "torchplan/Maze2D-v0"])
def test_vector_env_on_each_device_matches_cpu(env_id, device):
    runs = []
    for dev in ("cpu", str(device)):
        env = gym.make_vec(env_id, num_envs=16, device=dev, max_steps=5)
        obs, _ = env.reset(seed=0)
        trace = [obs["observation"]]
        for _ in range(8):
            obs, reward, terminated, truncated, _ = env.step(env.unwrapped.expert_action())
            assert obs["observation"].device.type == torch.device(dev).type
            trace += [obs["observation"], reward, terminated.float(), truncated.float()]
        runs.append(torch.cat([t.reshape(-1).cpu() for t in trace]))
    torch.testing.assert_close(runs[0], runs[1], atol=1e-4, rtol=0)


def test_registration_is_explicit_and_bounds_episodes():
    """``import torchplan`` leaves Gymnasium alone; ``import torchplan.envs`` registers every id
    with a step limit no shorter than any level's own truncation."""
    import subprocess
    import sys

    code = "import sys, torchplan, torchplan.knn; print('gymnasium' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    from torchplan.envs._tasks import Maze2DTask, PandaReachTask, PianoMoverTask

    tasks = {
        "torchplan/PandaReach-v0": PandaReachTask,
        "torchplan/Maze2D-v0": Maze2DTask,
        "torchplan/PianoMover-v0": PianoMoverTask,
    }
    assert set(tasks) == set(ENV_IDS)
    for env_id, task in tasks.items():
        longest = max(level.max_steps for level in task.LEVELS.values())
        assert gym.spec(env_id).max_episode_steps == longest


def test_make_vec_step_limit_is_an_upper_bound():
    assert gym.make_vec("torchplan/Maze2D-v0", num_envs=2).core.max_steps == 100
    assert gym.make_vec("torchplan/Maze2D-v0", num_envs=2, level=2).core.max_steps == 250
    venv = gym.make_vec("torchplan/Maze2D-v0", num_envs=2, max_episode_steps=7)
    assert venv.core.max_steps == 7
    with pytest.raises(InputError, match="max_episode_steps"):
        gym.make_vec("torchplan/Maze2D-v0", num_envs=2, max_episode_steps=0)
