"""PPO (stable-baselines3) on ``torchplan/Maze2D-v0``: a disc robot learns to reach goals among
random discs, and is compared with a random policy and with the planner's expert.

The observation includes the scene's discs (``scene_observation=True``) so that the policy can
learn to go around them; training and scoring are shared with example 11 (``_common.py``).

    python examples/10_ppo_maze2d.py            # 1.5M steps, ~4 minutes on one thread
    python examples/10_ppo_maze2d.py --fast     # a smoke run (what the test runs)

Needs the ``rl`` extra (stable-baselines3).
"""

from __future__ import annotations

from _common import run_ppo


def main(argv: list[str] | None = None) -> dict:
    return run_ppo("torchplan/Maze2D-v0", argv, __doc__, steps=1_500_000, net_arch=[128, 128])


if __name__ == "__main__":
    main()
