"""Clone the planner into a policy: behaviour cloning with DAgger on ``torchplan/Maze2D-v0``.

The expert is the environment's ``expert_action``: the next step along the PRM's path to the
goal, planned for all environments of the batch in one call. A small MLP sees what the policy
will see at test time (goal offset, clearance and the scene's discs relative to the robot; no
planner) and learns the expert's action by regression. DAgger (Ross et al., 2011) then runs
the student, asks the expert what it would have done in the states the student reaches, and
retrains on everything gathered. All of it runs on the native batch, torch in and out, on
its device.

Each policy is scored on the same 100 evaluation episodes (seeds never used in training).

    python examples/12_clone_expert.py            # level 1, 8 DAgger rounds, ~4 minutes
    python examples/12_clone_expert.py --fast     # a smoke run (what the test runs)
"""

from __future__ import annotations

import time

import _common
import gymnasium as gym
import torch
from torch import nn

import torchplan.envs  # noqa: F401  (registers the environments)
from torchplan.envs import success_rate

ENV_ID = "torchplan/Maze2D-v0"
EVAL_SEED = 1_000_000


def features(obs: dict[str, torch.Tensor]) -> torch.Tensor:
    """What the student sees, in the robot's frame: the goal's offset, the clearance, and the
    discs' offsets and radii, nearest first (the observation vector is the position (2), the
    clearance (1) and the discs (3 each)). Relative, sorted inputs let a small MLP generalise
    across scenes far better than raw coordinates."""
    q, goal, vec = obs["achieved_goal"], obs["desired_goal"], obs["observation"]
    discs = vec[:, 3:].reshape(vec.shape[0], -1, 3)
    offset = discs[..., :2] - q[:, None]
    gap = offset.norm(dim=-1) - discs[..., 2]
    order = gap.argsort(1)
    near = torch.cat([offset, discs[..., 2:]], -1).gather(1, order[..., None].expand(-1, -1, 3))
    return torch.cat([goal - q, vec[:, 2:3], near.flatten(1)], 1)


def collect(env, policy, beta: float, seed: int, gen: torch.Generator):
    """One wave of episodes (one per environment): returns the states seen and the expert's
    actions there. The student acts, except that with probability ``beta`` per step the
    expert's action is executed (beta = 1: pure expert demonstrations)."""
    obs, _ = env.reset(seed=seed)
    n = env.num_envs
    active = torch.ones(n, dtype=torch.bool)
    states, labels = [], []
    while bool(active.any()):
        expert = env.expert_action(obs, mask=active)
        x = features(obs)
        states.append(x[active])
        labels.append(expert[active])
        if beta >= 1.0:
            action = expert
        else:
            with torch.no_grad():
                student = policy(x).clamp(-1, 1)
            pick = torch.rand(n, 1, generator=gen) < beta
            action = torch.where(pick, expert, student)
        obs, _, terminated, truncated, _ = env.step(action)
        active &= ~(terminated | truncated)
    return torch.cat(states), torch.cat(labels)


def fit(policy: nn.Module, x: torch.Tensor, y: torch.Tensor, epochs: int, gen) -> float:
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    n = x.shape[0]
    batch = 512
    loss = torch.tensor(0.0)
    for _ in range(epochs):
        order = torch.randperm(n, generator=gen)
        for i in range(0, n, batch):
            idx = order[i : i + batch]
            loss = (policy(x[idx]) - y[idx]).square().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    return float(loss.detach())


def main(argv: list[str] | None = None) -> dict:
    parser = _common.parser(__doc__, level=1, envs=128)
    parser.add_argument("--rounds", type=int, default=8, help="DAgger rounds after cloning")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    rounds = 1 if args.fast else args.rounds
    waves = 1 if args.fast else 4  # expert demonstration waves before DAgger
    num_envs = 16 if args.fast else args.envs
    episodes = 10 if args.fast else args.episodes
    epochs = 3 if args.fast else 10
    kwargs = {"level": args.level, "scene_observation": True}
    env = gym.make_vec(ENV_ID, num_envs=num_envs, **kwargs)
    dim = env.single_observation_space["observation"].shape[0]  # as many as features() makes
    policy = nn.Sequential(
        nn.Linear(dim, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
        nn.Linear(256, env.unwrapped.core.dof),
    )  # fmt: skip
    t0 = time.perf_counter()
    xs, ys = [], []
    seed = args.seed * 10_000
    for _ in range(waves):  # behaviour cloning on expert demonstrations
        x, y = collect(env, policy, 1.0, seed, gen)
        xs.append(x)
        ys.append(y)
        seed += num_envs
    loss = fit(policy, torch.cat(xs), torch.cat(ys), epochs, gen)
    for r in range(rounds):  # DAgger: the student drives, the expert labels
        beta = 0.5 ** (r + 1)
        x, y = collect(env, policy, beta, seed, gen)
        seed += num_envs
        xs.append(x)
        ys.append(y)
        loss = fit(policy, torch.cat(xs), torch.cat(ys), epochs, gen)
        print(f"round {r + 1}: {sum(len(v) for v in xs)} labelled states, loss {loss:.4f}")
    train_s = time.perf_counter() - t0

    test = gym.make_vec(ENV_ID, num_envs=episodes, **kwargs)
    dof = test.unwrapped.core.dof

    def trained(obs, active):
        with torch.no_grad():
            return policy(features(obs)).clamp(-1, 1)

    policies = {
        "trained": trained,
        "random": lambda obs, active: torch.rand(episodes, dof, generator=gen) * 2 - 1,
        "expert": lambda obs, active: test.unwrapped.expert_action(obs, mask=active),
    }
    rates = {name: success_rate(test, act, seed=EVAL_SEED) for name, act in policies.items()}
    print(f"{ENV_ID} level {args.level}: cloned in {train_s:.0f} s")
    print(
        f"success over {episodes} episodes: trained {rates['trained']:.2f}, "
        f"random {rates['random']:.2f}, expert {rates['expert']:.2f}"
    )
    return {**rates, "train_seconds": train_s, "loss": loss}


if __name__ == "__main__":
    main()
