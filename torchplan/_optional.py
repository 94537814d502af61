"""Optional dependencies: import one by name, or say which extra of torchplan installs it.

The core (``pip install torchplan``) brings torch, numpy, pytorch-kinematics, lxml and PyYAML.
Everything else is imported where it is used, through :func:`require`, so a missing package is
reported with the extra that brings it::

    trimesh = require("trimesh", what="Robot.from_urdf (collision meshes)")
    # MissingDependencyError: Robot.from_urdf (collision meshes) needs trimesh, which is not
    # installed: pip install 'torchplan[mesh]'
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import NamedTuple

from torchplan.errors import MissingDependencyError

__all__ = ["OPTIONAL", "OptionalPackage", "optional", "require"]


class OptionalPackage(NamedTuple):
    """Where an optional module comes from: its distribution on PyPI and torchplan's extra."""

    distribution: str
    extra: str


# top-level module -> where it comes from; the extras are those of pyproject.toml
OPTIONAL: dict[str, OptionalPackage] = {
    "trimesh": OptionalPackage("trimesh", "mesh"),
    "rtree": OptionalPackage("rtree", "mesh"),
    "scipy": OptionalPackage("scipy", "mesh"),
    "gymnasium": OptionalPackage("gymnasium", "envs"),
    "matplotlib": OptionalPackage("matplotlib", "viz"),
    "mpl_toolkits": OptionalPackage("matplotlib", "viz"),
    "stable_baselines3": OptionalPackage("stable-baselines3", "rl"),
    "faiss": OptionalPackage("faiss-cpu", "bench"),
    "hnswlib": OptionalPackage("hnswlib", "bench"),
    "fcl": OptionalPackage("python-fcl", "bench"),
    "ompl": OptionalPackage("ompl", "bench"),
    "tqdm": OptionalPackage("tqdm", "bench"),
}


def _is_missing(error: ModuleNotFoundError, module: str) -> bool:
    """Whether ``error`` says that ``module`` itself (or a package above it) is absent, rather
    than something that an installed ``module`` imports."""
    missing = error.name or ""
    return missing == module or module.startswith(missing + ".")


def require(module: str, extra: str | None = None, *, what: str | None = None) -> ModuleType:
    """Import ``module`` (dotted names allowed) and return it.

    Args:
        module: the module to import, e.g. ``"scipy.spatial"``.
        extra: the torchplan extra that installs it; by default the one :data:`OPTIONAL` gives
            for its top-level package.
        what: the feature that needs it, named in the error (default: ``"torchplan"``).

    Raises:
        MissingDependencyError: a ``ModuleNotFoundError`` naming the package and the
            ``pip install 'torchplan[extra]'`` that brings it. An installed package that fails
            on its own missing dependency raises that error unchanged.
    """
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as error:
        if not _is_missing(error, module):
            raise
        top = module.split(".")[0]
        known = OPTIONAL.get(top)
        extra = extra or (known.extra if known else None)
        distribution = known.distribution if known else top
        install = f"pip install 'torchplan[{extra}]'" if extra else f"pip install {distribution}"
        raise MissingDependencyError(
            f"{what or 'torchplan'} needs {distribution}, which is not installed: {install}",
            module=module,
            extra=extra,
        ) from error


def optional(module: str) -> ModuleType | None:
    """``module`` if it can be imported, else None: for things that only decorate (progress
    bars) and work the same without it."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as error:
        if not _is_missing(error, module):
            raise
        return None
