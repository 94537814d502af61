"""From planner to policy through a dataset: generate expert episodes of ``torchplan/Maze2D-v0``
as a Minari dataset, load it back, clone the expert by regression in plain torch, score it.

The dataset is made by :func:`torchplan.data.generate` (scenes, starts and goals drawn from
environment seeds; paths planned in batches by the environment's PRM; the expert's rollouts
along them), in one process or, with ``--ray``, as Ray tasks. It is read back with Minari like
any offline dataset: episodes of observations and actions, plus each episode's plan metadata.
A small MLP sees the goal's offset, the clearance and the nearest discs in the robot's frame,
and learns the expert's action. Each policy (the clone, a random one, the expert itself) is
scored by :func:`torchplan.envs.success_rate` on the same evaluation episodes, whose seeds the
dataset never used.

    python examples/13_dataset_bc.py               # 4000 episodes, level 1, a few minutes
    python examples/13_dataset_bc.py --quick       # a smoke run (what the test runs)
"""

from __future__ import annotations

import argparse
import tempfile
import time

import gymnasium as gym
import torch
from torch import nn

import torchplan.envs  # noqa: F401  (registers the environments)
from torchplan.data import GenerateConfig, episode_metadata, generate, load_dataset
from torchplan.envs import success_rate

ENV_ID = "torchplan/Maze2D-v0"
EVAL_SEED = 1_000_000  # the dataset seeds its episodes from --seed up


def features(q: torch.Tensor, goal: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
    """(B, F) inputs in the robot's frame: goal offset, clearance, discs nearest first (the
    observation vector is the position (2), the clearance (1), the discs (3 each))."""
    discs = vec[:, 3:].reshape(vec.shape[0], -1, 3)
    offset = discs[..., :2] - q[:, None]
    order = (offset.norm(dim=-1) - discs[..., 2]).argsort(1)
    near = torch.cat([offset, discs[..., 2:]], -1).gather(1, order[..., None].expand(-1, -1, 3))
    return torch.cat([goal - q, vec[:, 2:3], near.flatten(1)], 1)


def to_training_set(dataset) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Every (state, expert action) pair of the dataset, and a count of the plan statuses."""
    xs, ys = [], []
    for episode in dataset.iterate_episodes():
        o = {k: torch.from_numpy(v[:-1]) for k, v in episode.observations.items()}
        xs.append(features(o["achieved_goal"], o["desired_goal"], o["observation"]))
        ys.append(torch.from_numpy(episode.actions))
    metas = episode_metadata(dataset, range(dataset.total_episodes))
    status: dict[str, int] = {}
    for m in metas:
        status[m["plan"]["status_name"]] = status.get(m["plan"]["status_name"], 0) + 1
    return torch.cat(xs), torch.cat(ys), status


def fit(policy: nn.Module, x: torch.Tensor, y: torch.Tensor, epochs: int, gen) -> float:
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    loss = torch.tensor(0.0)
    for _ in range(epochs):
        order = torch.randperm(x.shape[0], generator=gen)
        for i in range(0, x.shape[0], 512):
            idx = order[i : i + 512]
            loss = (policy(x[idx]) - y[idx]).square().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    return float(loss.detach())


def main(argv: list[str] | None = None) -> dict:
    flags = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    flags.add_argument("--quick", action="store_true", help="32 episodes, 10 evaluations")
    flags.add_argument("--episodes", type=int, default=4000, help="dataset episodes")
    flags.add_argument("--shards", type=int, default=8)
    flags.add_argument("--level", type=int, default=1, help="task level (0 easy ... 2 hard)")
    flags.add_argument("--epochs", type=int, default=30)
    flags.add_argument("--eval-episodes", type=int, default=100)
    flags.add_argument("--out", default=None, help="datasets root (default: a temporary one)")
    flags.add_argument("--ray", action="store_true", help="generate the shards as Ray tasks")
    flags.add_argument("--seed", type=int, default=0)
    flags.add_argument("--threads", type=int, default=1, help="torch CPU threads (0: keep)")
    args = flags.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    episodes = 32 if args.quick else args.episodes
    shards = 2 if args.quick else args.shards
    epochs = 3 if args.quick else args.epochs
    evals = 10 if args.quick else args.eval_episodes
    env_kwargs = {"level": args.level, "scene_observation": True}
    config = GenerateConfig(
        ENV_ID, episodes=episodes, shards=shards, seed=args.seed, env_kwargs=env_kwargs,
        dataset_id=f"torchplan/maze2d-level{args.level}/expert-{episodes}-v0",
    )  # fmt: skip
    root = args.out or tempfile.mkdtemp(prefix="torchplan-datasets-")
    report = generate(root, config, use_ray=args.ray, progress=not args.quick)
    print(
        f"dataset {config.dataset_id}: {report.episodes} episodes, {report.steps} steps in "
        f"{report.seconds:.1f} s under {root}"
    )

    dataset = load_dataset(root, config.dataset_id)  # a minari.MinariDataset
    x, y, status = to_training_set(dataset)
    print(f"plan status of the episodes: {status}; {x.shape[0]} (state, action) pairs")
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    policy = nn.Sequential(
        nn.Linear(x.shape[1], 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
        nn.Linear(256, y.shape[1]),
    )  # fmt: skip
    t0 = time.perf_counter()
    loss = fit(policy, x, y, epochs, gen)
    train_s = time.perf_counter() - t0

    test = gym.make_vec(ENV_ID, num_envs=evals, **env_kwargs)
    dof = test.unwrapped.core.dof

    def cloned(obs, active):
        with torch.no_grad():
            inputs = features(obs["achieved_goal"], obs["desired_goal"], obs["observation"])
            return policy(inputs).clamp(-1, 1)

    policies = {
        "trained": cloned,
        "random": lambda obs, active: torch.rand(evals, dof, generator=gen) * 2 - 1,
        "expert": lambda obs, active: test.unwrapped.expert_action(obs, mask=active),
    }
    rates = {name: success_rate(test, act, seed=EVAL_SEED) for name, act in policies.items()}
    print(f"{ENV_ID} level {args.level}: cloned from {report.episodes} episodes in {train_s:.0f} s")
    print(
        f"success over {evals} episodes: trained {rates['trained']:.2f}, "
        f"random {rates['random']:.2f}, expert {rates['expert']:.2f}"
    )
    return {
        **rates,
        "loss": loss,
        "train_seconds": train_s,
        "episodes": report.episodes,
        "dataset_success": report.summary["success_rate"],
        "status": status,
    }


if __name__ == "__main__":
    main()
