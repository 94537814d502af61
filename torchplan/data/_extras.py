"""Optional packages: a missing one raises an ImportError that names the extra to install."""

from __future__ import annotations

import importlib.util

__all__ = ["has", "require"]

# module -> the torchplan extra that installs it
EXTRA = {
    "minari": "data",
    "h5py": "data",
    "ray": "data",
    "tqdm": "data",
    "torchrl": "torchrl",
    "tensordict": "torchrl",
}


def has(module: str) -> bool:
    """Whether ``module`` can be imported (without importing it)."""
    return importlib.util.find_spec(module) is not None


def require(*modules: str) -> None:
    """Raise ImportError naming the extra (``pip install 'torchplan[data]'``) for the first of
    ``modules`` that is not installed."""
    for module in modules:
        if not has(module):
            extra = EXTRA.get(module, "data")
            raise ImportError(
                f"torchplan.data needs {module!r}, which is not installed: "
                f"pip install 'torchplan[{extra}]'"
            )
