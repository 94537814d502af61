"""What the learning examples (10, 11, 12) share: their command-line flags, and for 10 and 11
stable-baselines3's PPO trained on a native torchplan batch, then scored against a random
policy and the planner's expert.

The environment is the native batch (``gymnasium.make_vec``) seen by SB3 through
:func:`torchplan.envs.to_sb3`, with the scene in the observation (``scene_observation=True``)
so that the policy can learn to go around obstacles. Each policy is scored by
:func:`torchplan.envs.success_rate` on the same 100 evaluation episodes (seeds never used in
training): the share that reaches the goal within the episode's step limit.

PPO needs the ``rl`` extra (stable-baselines3). Not an example to run by itself.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import torch

import torchplan.envs  # noqa: F401  (registers the environments)
from torchplan.envs import NumpyVectorEnv, success_rate, to_sb3

EVAL_SEED = 1_000_000  # training seeds the environments from 0 up


def parser(doc: str, level: int, envs: int) -> argparse.ArgumentParser:
    """The flags every learning example takes (``--fast`` for the smoke run the tests use)."""
    out = argparse.ArgumentParser(description=doc.splitlines()[0])
    out.add_argument("--fast", action="store_true", help="a tiny budget and 10 episodes")
    out.add_argument("--level", type=int, default=level, help="task level (0 easy ... 2 hard)")
    out.add_argument("--envs", type=int, default=envs, help="parallel environments")
    out.add_argument("--episodes", type=int, default=100, help="evaluation episodes")
    out.add_argument("--seed", type=int, default=0)
    out.add_argument("--threads", type=int, default=1, help="torch CPU threads (0: keep)")
    return out


def run_ppo(env_id: str, argv: list[str] | None, doc: str, steps: int, net_arch: list[int]):
    """Parse the example's flags, train PPO on ``env_id``, print and return the success rates
    {"trained", "random", "expert"} (and "steps", "train_seconds")."""
    flags = parser(doc, level=0, envs=32)
    flags.add_argument("--steps", type=int, default=steps, help="PPO environment steps")
    args = flags.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from stable_baselines3 import PPO

    steps = 4096 if args.fast else args.steps
    episodes = 10 if args.fast else args.episodes
    torch.manual_seed(args.seed)
    kwargs = {"level": args.level, "scene_observation": True}
    venv = to_sb3(gym.make_vec(env_id, num_envs=args.envs, **kwargs))
    venv.seed(args.seed)
    model = PPO(
        "MultiInputPolicy",
        venv,
        n_steps=128,
        batch_size=1024,
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.98,
        policy_kwargs={"net_arch": net_arch},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    train_s = time.perf_counter() - t0

    env = NumpyVectorEnv(gym.make_vec(env_id, num_envs=episodes, **kwargs))
    env.action_space.seed(args.seed)
    policies = {
        "trained": lambda obs, active: model.predict(obs, deterministic=True)[0],
        "random": lambda obs, active: env.action_space.sample(),
        "expert": lambda obs, active: env.expert_action(obs, mask=active),  # plans once each
    }
    rates = {name: success_rate(env, act, seed=EVAL_SEED) for name, act in policies.items()}
    print(
        f"{env_id} level {args.level}: PPO {steps} steps in {train_s:.0f} s "
        f"({steps / train_s:.0f} steps/s)"
    )
    print(
        f"success over {episodes} episodes: trained {rates['trained']:.2f}, "
        f"random {rates['random']:.2f}, expert {rates['expert']:.2f}"
    )
    return {**rates, "steps": steps, "train_seconds": train_s}
