"""torchplan: batched, device-resident motion planning in PyTorch.

The public API, kept small::

    import torchplan as tp
    from torchplan.knn import LSHIndex, LSHConfig, knn_brute

    robot = tp.Robot.builtin("panda")
    checker = tp.CollisionChecker(robot, tp.World.from_moveit_scene(path))
    result = tp.PRM(checker, tp.PRMConfig(num_samples=20_000)).plan(start, goal)

Names are imported on first use, so ``import torchplan`` stays cheap.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING

try:  # pyproject.toml is the one place the version is written
    __version__ = version("torchplan")
except PackageNotFoundError:  # pragma: no cover - a source tree that was never installed
    __version__ = "0+unknown"

# public name -> module that defines it
_EXPORTS = {
    "LSHIndex": "torchplan.knn",
    "LSHConfig": "torchplan.knn",
    "KNNResult": "torchplan.knn",
    "knn_brute": "torchplan.knn",
    "Robot": "torchplan.robot",
    "World": "torchplan.world",
    "CollisionChecker": "torchplan.collision",
    "CheckerConfig": "torchplan.collision",
    "MotionCheck": "torchplan.collision",
    "PRM": "torchplan.planners",
    "PRMConfig": "torchplan.planners",
    "PlanResult": "torchplan.planners",
    "PlanStatus": "torchplan.planners",
    "plan_batch": "torchplan.planners",
}
_SUBMODULES = {"knn", "robot", "world", "collision", "planners", "scenes", "envs", "errors"}

__all__ = sorted([*_EXPORTS, *_SUBMODULES, "__version__"])

if TYPE_CHECKING:  # pragma: no cover
    from torchplan.knn import KNNResult, LSHConfig, LSHIndex, knn_brute  # noqa: F401


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    if name in _SUBMODULES:
        module = importlib.import_module(f"torchplan.{name}")
        globals()[name] = module
        return module
    raise AttributeError(f"module 'torchplan' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
