"""PPO (stable-baselines3) on ``torchplan/Maze2D-v0``: a disc robot learns to reach goals among
random discs, and is compared with a random policy and with the planner's expert.

The environment is the native batch (``gymnasium.make_vec``) seen by SB3 through
:func:`torchplan.envs.to_sb3`; the observation includes the scene's discs
(``scene_observation=True``) so that the policy can learn to go around them. Each policy is
scored on the same 100 evaluation episodes (seeds never used in training): the share that
reaches the goal within the episode's step limit.

    python examples/10_ppo_maze2d.py            # 1.5M steps, a few minutes on 2 cores
    python examples/10_ppo_maze2d.py --fast     # a smoke run (what the test runs)

Needs the ``rl`` extra (stable-baselines3).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

import torchplan  # noqa: F401  (registers the environments)
from torchplan.envs import NumpyVectorEnv, to_sb3

ENV_ID = "torchplan/Maze2D-v0"
EVAL_SEED = 1_000_000  # training uses seeds 0 ... num_envs - 1


def success_rate(act, env_kwargs: dict, episodes: int = 100, seed: int = EVAL_SEED) -> float:
    """Share of ``episodes`` first episodes (one per environment) that reach the goal.

    act(env, obs, active) -> (N, dof) numpy actions, ``active`` marking the environments still
    in their first episode; the environment is a NumpyVectorEnv."""
    env = NumpyVectorEnv(gym.make_vec(ENV_ID, num_envs=episodes, **env_kwargs))
    obs, _ = env.reset(seed=seed)
    done = np.zeros(episodes, bool)
    success = np.zeros(episodes, bool)
    while not done.all():
        obs, _, terminated, truncated, info = env.step(act(env, obs, ~done))
        ended = (terminated | truncated) & ~done
        success |= ended & info["final_info"]["is_success"]
        done |= ended
    return float(success.mean())


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast", action="store_true", help="a few thousand steps, 10 episodes")
    parser.add_argument("--steps", type=int, default=1_500_000, help="PPO environment steps")
    parser.add_argument("--level", type=int, default=0, help="task level (0 easy ... 2 hard)")
    parser.add_argument("--envs", type=int, default=32, help="parallel environments")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (0: keep)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from stable_baselines3 import PPO

    steps = 4096 if args.fast else args.steps
    episodes = 10 if args.fast else 100
    torch.manual_seed(args.seed)
    kwargs = {"level": args.level, "scene_observation": True}
    venv = to_sb3(gym.make_vec(ENV_ID, num_envs=args.envs, **kwargs))
    venv.seed(args.seed)
    model = PPO(
        "MultiInputPolicy",
        venv,
        n_steps=128,
        batch_size=1024,
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.98,
        policy_kwargs={"net_arch": [128, 128]},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    train_s = time.perf_counter() - t0

    def trained(env, obs, active):
        return model.predict(obs, deterministic=True)[0]

    def random_policy(env, obs, active):
        return env.action_space.sample()

    def expert(env, obs, active):  # plans each evaluation episode once
        return env.expert_action(obs, mask=active)

    rates = {
        "trained": success_rate(trained, kwargs, episodes),
        "random": success_rate(random_policy, kwargs, episodes),
        "expert": success_rate(expert, kwargs, episodes),
    }
    print(
        f"{ENV_ID} level {args.level}: PPO {steps} steps in {train_s:.0f} s "
        f"({steps / train_s:.0f} steps/s)"
    )
    print(
        f"success over {episodes} episodes: trained {rates['trained']:.2f}, "
        f"random {rates['random']:.2f}, expert {rates['expert']:.2f}"
    )
    return {**rates, "steps": steps, "train_seconds": train_s}


if __name__ == "__main__":
    main()
