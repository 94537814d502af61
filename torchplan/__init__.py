"""torchplan: batched, device-resident motion planning in PyTorch.

The public API, kept small::

    import torchplan as tp
    from torchplan.knn import LSHIndex, LSHConfig, knn_brute

    robot = tp.Robot.builtin("panda")
    checker = tp.CollisionChecker(robot, tp.World.from_moveit_scene(path))
    result = tp.PRM(checker, tp.PRMConfig(num_samples=20_000)).plan(start, goal)

Names are imported on first use, so ``import torchplan`` stays cheap, and importing it changes
nothing outside the package: no Gymnasium registration (``import torchplan.envs`` does that),
no matplotlib backend, no logging configuration.

Fallbacks, cache problems and tuning decisions are logged to the ``"torchplan"`` logger (and its
children, ``"torchplan.robot"`` and so on). It has a ``NullHandler``, the library convention, so
nothing is shown until the application configures logging, e.g.
``logging.basicConfig(level=logging.INFO)``.
"""

from __future__ import annotations

import importlib
import logging
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

try:  # pyproject.toml is the one place the version is written
    __version__ = version("torchplan")
except PackageNotFoundError:  # pragma: no cover - a source tree that was never installed
    __version__ = "0+unknown"

# the library's log lines reach the application's handlers only: none of its own
logging.getLogger(__name__).addHandler(logging.NullHandler())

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

if TYPE_CHECKING:  # pragma: no cover - what type checkers see of the lazy names
    from torchplan import collision, envs, errors, knn, planners, robot, scenes, world  # noqa: F401
    from torchplan.collision import CheckerConfig, CollisionChecker, MotionCheck  # noqa: F401
    from torchplan.knn import KNNResult, LSHConfig, LSHIndex, knn_brute  # noqa: F401
    from torchplan.planners import PRM, PlanResult, PlanStatus, PRMConfig, plan_batch  # noqa: F401
    from torchplan.robot import Robot  # noqa: F401
    from torchplan.world import World  # noqa: F401


def __getattr__(name: str) -> Any:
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
