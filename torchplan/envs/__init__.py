"""Gymnasium environments with the planner inside the agent's loop.

Registered with Gymnasium by ``import torchplan.envs``::

    import gymnasium as gym
    import torchplan.envs  # noqa: F401  (registers the torchplan/ environments)

    env = gym.make("torchplan/Maze2D-v0", level=1, planner_hint=True, render_mode="rgb_array")
    venv = gym.make_vec("torchplan/PandaReach-v0", num_envs=4096, device="cuda")
    obs, info = venv.reset(seed=0)                # dict of (4096, ...) tensors
    obs, reward, terminated, truncated, info = venv.step(venv.unwrapped.expert_action())

* ``torchplan/PandaReach-v0``: the Panda in a table, shelf or cage scene drawn per episode;
* ``torchplan/Maze2D-v0``: a disc robot among random or given discs;
* ``torchplan/PianoMover-v0``: a piano-like free flyer (SE(3)) through a doorway.

:class:`PlanningEnv` is the single environment (numpy), :class:`PlanningVectorEnv` the native
batch (torch, same-step autoreset, partial reset); :class:`NumpyVectorEnv` and :func:`to_sb3`
adapt the batch (:class:`TorchRLEnv` to TorchRL, with the ``torchrl`` extra);
:func:`success_rate` scores a policy over one episode per environment;
``expert_action`` follows the PRM's path; :class:`PlannerActionWrapper` lets the planner carry
out large actions.
"""

from __future__ import annotations

import importlib

from torchplan.envs._registration import ENVIRONMENTS, register_environments

_EXPORTS = {
    "EnvConfig": "torchplan.envs._core",
    "PATH_REJECTED": "torchplan.envs._core",
    "PlanningEnv": "torchplan.envs._single",
    "PandaReachEnv": "torchplan.envs._single",
    "Maze2DEnv": "torchplan.envs._single",
    "PianoMoverEnv": "torchplan.envs._single",
    "PlanningVectorEnv": "torchplan.envs._vector",
    "PandaReachVectorEnv": "torchplan.envs._vector",
    "Maze2DVectorEnv": "torchplan.envs._vector",
    "PianoMoverVectorEnv": "torchplan.envs._vector",
    "NumpyVectorEnv": "torchplan.envs._vector",
    "to_sb3": "torchplan.envs._vector",
    "success_rate": "torchplan.envs._vector",
    "PlannerActionWrapper": "torchplan.envs._wrappers",
    "TorchRLEnv": "torchplan.envs._torchrl",
    "BoxScenes": "torchplan.envs._kernels",
    "DiscScenes": "torchplan.envs._kernels",
    "SphereRobotClearance": "torchplan.envs._kernels",
    "random_panda_scenes": "torchplan.envs._scenes",
    "random_piano_rooms": "torchplan.envs._scenes",
    "random_discs": "torchplan.envs._scenes",
    "load_discs": "torchplan.envs._scenes",
}
ENV_IDS = tuple(ENVIRONMENTS)

register_environments()

__all__ = sorted([*_EXPORTS, "ENV_IDS"])


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'torchplan.envs' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
