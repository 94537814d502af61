"""PPO (stable-baselines3) on ``torchplan/PandaReach-v0``: the Panda learns to reach goal
configurations in tables, shelves and cages drawn anew each episode, and is compared with a
random policy and with the planner's expert.

The observation holds the joint angles, the clearance, the goal and the scene's boxes
(``scene_observation=True``); a step moves each joint by up to 0.05 rad and is blocked if it
would collide. Level 0 (goals 0.3-0.8 rad away) is learnable in minutes. Training and scoring
are shared with example 10 (``_common.py``).

    python examples/11_ppo_panda_reach.py           # 2M steps, ~20 minutes on one thread
    python examples/11_ppo_panda_reach.py --steps 800000   # ~8 minutes, already ~0.95
    python examples/11_ppo_panda_reach.py --fast    # a smoke run (what the test runs)

Needs the ``rl`` extra (stable-baselines3).
"""

from __future__ import annotations

from _common import run_ppo


def main(argv: list[str] | None = None) -> dict:
    return run_ppo("torchplan/PandaReach-v0", argv, __doc__, steps=2_000_000, net_arch=[256, 256])


if __name__ == "__main__":
    main()
