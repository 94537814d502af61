"""Built-in planning problems and loaders for benchmark problem files.

::

    import torchplan as tp

    problem = tp.scenes.load("piano")            # built-in: piano, helicopter, disc2d
    problem = tp.scenes.load("box_panda/0001")   # a shared MotionBenchMaker problem
    problem = tp.scenes.load("scene0001.yaml")   # a problem file (MoveIt scene, disc file)
    problem = tp.scenes.load("Apartment.cfg", scale=0.0254)   # an OMPL.app problem
    problem = tp.scenes.load("disc2d", num_queries=4, seed=1)   # kwargs go to the constructor

    prm = problem.prm(tp.PRMConfig(num_samples=50_000, k=15))
    result = prm.plan(problem.start, problem.goal)
    problem.path_is_valid(result.paths()[0])
    tp.scenes.plot_path(problem, result.paths()[0], "piano.png")

A :class:`Problem` holds a robot and a world (checked by ``tp.CollisionChecker``) or a validity
function and a configuration space, and the queries ``start``/``goal`` ((dof,) or (B, dof)).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from torchplan.scenes._discs import (
    DiscValidity,
    disc_world,
    random_disc_world,
    read_disc_obstacles,
    read_disc_queries,
)
from torchplan.scenes._mbm import MBMEntry, load_mbm, mbm_problems, mbm_root
from torchplan.scenes._omplapp import (
    OMPLAppProblem,
    load_omplapp,
    read_omplapp_cfg,
    read_omplapp_mesh,
    read_omplapp_path,
)
from torchplan.scenes._plot import plot_path
from torchplan.scenes._problem import Problem, ProblemError
from torchplan.scenes._rigid import helicopter, piano

__all__ = [
    "BUILTIN_PROBLEMS",
    "DiscValidity",
    "MBMEntry",
    "OMPLAppProblem",
    "Problem",
    "ProblemError",
    "disc_world",
    "get",
    "helicopter",
    "load",
    "load_mbm",
    "load_omplapp",
    "mbm_problems",
    "mbm_root",
    "piano",
    "plot_path",
    "random_disc_world",
    "read_disc_obstacles",
    "read_disc_queries",
    "read_omplapp_cfg",
    "read_omplapp_mesh",
    "read_omplapp_path",
]

# name -> constructor of a problem that needs no files
BUILTIN_PROBLEMS: dict[str, Callable[..., Problem]] = {
    "piano": piano,
    "helicopter": helicopter,
    "disc2d": random_disc_world,
}


def get(name: str, **kwargs: Any) -> Problem:
    """Deprecated: use :func:`load`, which takes the same names (and files)."""
    import warnings

    warnings.warn(
        "tp.scenes.get(name) is deprecated; use tp.scenes.load(name)",
        DeprecationWarning,
        stacklevel=2,
    )
    return _builtin(name, **kwargs)


def _builtin(name: str, **kwargs: Any) -> Problem:
    if name not in BUILTIN_PROBLEMS:
        raise ProblemError(
            f"tp.scenes.load(name): unknown problem {name!r}; built-in: "
            f"{', '.join(sorted(BUILTIN_PROBLEMS))}"
        )
    return BUILTIN_PROBLEMS[name](**kwargs)


_MBM_NAME = re.compile(r"^(?:mbm:)?([a-z_]+?)(?:_panda)?/(\d{1,4})$")


def load(spec: str | Path, request: str | Path | None = None, **kwargs: Any) -> Problem:
    """A problem from a name or a file, as ``torchplan plan PROBLEM`` takes it.

    ``spec`` is one of:

    - a built-in name (:data:`BUILTIN_PROBLEMS`: ``piano``, ``helicopter``, ``disc2d``);
    - ``ompl2d``: OMPL's disc world in the shared data (``$TORCHPLAN_SHARED/data/ompl2d``);
    - a shared MotionBenchMaker problem ``SCENARIO/N`` (``box/1``, ``box_panda/0001``);
    - a MoveIt scene file ``.../sceneNNNN.yaml`` (its request is ``request`` or
      ``requestNNNN.yaml`` beside it);
    - a disc obstacle file ``*.txt`` (``circle_obstacles.txt``; queries beside it if present);
    - an OMPL.app problem ``*.cfg`` (:func:`load_omplapp`; ``scale=`` for its units).

    ``kwargs`` go to the constructor (e.g. ``robot_radius`` for disc worlds). Raises
    :class:`ProblemError` (a ValueError) for unknown names and missing or malformed files.
    """
    from torchplan._paths import shared_dir

    text = str(spec)
    if text in BUILTIN_PROBLEMS:
        return _builtin(text, **kwargs)
    if text == "ompl2d":
        shared = shared_dir()
        if shared is None or not (shared / "data" / "ompl2d").is_dir():
            raise ProblemError(
                "problem 'ompl2d': the shared data folder was not found; set TORCHPLAN_SHARED to "
                "the folder holding data/ompl2d (or use 'disc2d', generated without files)"
            )
        return disc_world(shared / "data" / "ompl2d" / "circle_obstacles.txt", **kwargs)
    path = Path(text)
    if path.suffix.lower() in (".yaml", ".yml"):
        if not path.is_file():
            raise ProblemError(f"problem {text!r}: no such file")
        if request is None:
            match = re.search(r"scene(\d+)\.ya?ml$", path.name)
            if match is None:
                raise ProblemError(
                    f"problem {text!r}: cannot tell its request file; pass the request "
                    "(a MoveIt MotionPlanRequest YAML) as well"
                )
            request = path.parent / f"request{match.group(1)}.yaml"
            if not request.is_file():
                raise ProblemError(f"problem {text!r}: its request {str(request)!r} is missing")
        return load_mbm(path, request, **kwargs)
    if path.suffix.lower() == ".cfg":
        return load_omplapp(path, **kwargs)
    if path.suffix.lower() == ".txt":
        if not path.is_file():
            raise ProblemError(f"problem {text!r}: no such file")
        return disc_world(path, request, **kwargs)
    match = _MBM_NAME.match(text)
    if match is not None:
        scenario, index = match.group(1), int(match.group(2))
        for entry in mbm_problems(scenarios=[scenario]):
            if entry.index == index:
                return entry.load(**kwargs)
        raise ProblemError(f"problem {text!r}: no problem {index} in scenario {scenario!r}")
    raise ProblemError(
        f"unknown problem {text!r}: expected a built-in name ({', '.join(sorted(BUILTIN_PROBLEMS))}"
        ", ompl2d), a MotionBenchMaker problem like 'box/1', a sceneNNNN.yaml file, a disc "
        "obstacle .txt file, or an OMPL.app .cfg problem"
    )
