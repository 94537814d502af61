"""The TorchRL adapter: TorchRL's own spec check, tensors on the env's device, and episodes the
same as the single environment's across TorchRL's resets."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

pytest.importorskip("torchrl")
pytest.importorskip("tensordict")

from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

import torchplan.envs  # noqa: F401  (registers the environments)
from torchplan.envs import ENV_IDS, TorchRLEnv
from torchplan.errors import InputError


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env_specs(env_id):
    env = TorchRLEnv(gym.make_vec(env_id, num_envs=3))
    env.set_seed(0)
    check_env_specs(env)
    assert env.batch_size == torch.Size([3])


def test_tensordicts_on_the_device(device):
    env = TorchRLEnv(gym.make_vec("torchplan/Maze2D-v0", num_envs=4, device=device))
    td = env.reset()
    assert isinstance(td, TensorDict) and td.device == device
    td = env.rollout(5, break_when_any_done=False)
    for key in ("observation", "achieved_goal", "reward", "done", "is_success"):
        value = td["next", key]
        assert isinstance(value, torch.Tensor) and value.device.type == device.type
    assert td["next", "observation"].shape == (4, 5, env.venv.core.obs_size)


def test_episodes_match_the_single_env():
    """Expert actions through TorchRL's rollout (its own resets of ended episodes): each
    environment's first two episodes are those of a single env seeded seed + i."""
    n, seed = 3, 40
    env = TorchRLEnv(gym.make_vec("torchplan/Maze2D-v0", num_envs=n))
    env.set_seed(seed)

    def expert(td):
        return td.set("action", env.venv.expert_action({"achieved_goal": td["achieved_goal"]}))

    td = env.rollout(120, expert, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    assert (done.sum(1) >= 2).all(), "each environment should finish two episodes"
    for i in range(n):
        single = gym.make("torchplan/Maze2D-v0")
        ends = torch.nonzero(done[i]).flatten().tolist()
        begin = 0
        for episode, end in enumerate(ends[:2]):
            obs, _ = single.reset(seed=seed + i) if episode == 0 else single.reset()
            np.testing.assert_allclose(obs["observation"], td["observation"][i, begin].numpy())
            for t in range(begin, end + 1):
                obs, reward, terminated, truncated, _ = single.step(td["action"][i, t].numpy())
                np.testing.assert_allclose(obs["observation"], td["next", "observation"][i, t])
                assert reward == pytest.approx(float(td["next", "reward"][i, t]), abs=1e-6)
            assert terminated or truncated
            begin = end + 1


def test_partial_reset_resets_only_the_masked():
    env = TorchRLEnv(gym.make_vec("torchplan/Maze2D-v0", num_envs=3))
    env.set_seed(0)
    first = env.reset()
    mask = torch.tensor([[False], [True], [False]])
    again = env.reset(first.clone().set("_reset", mask))
    goal0, goal1 = first["desired_goal"], again["desired_goal"]
    assert torch.equal(env.venv.core.goal, goal1)  # what TorchRL returns is the env's state
    assert torch.equal(goal0[0], goal1[0]) and torch.equal(goal0[2], goal1[2])
    assert not torch.equal(goal0[1], goal1[1])


def test_bad_input():
    with pytest.raises(InputError, match="PlanningVectorEnv"):
        TorchRLEnv(gym.make("torchplan/Maze2D-v0"))
