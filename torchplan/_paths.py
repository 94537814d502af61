"""Where the shared data lives, for tests and benchmarks (the package itself never needs it)."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["shared_dir"]


def shared_dir(required: bool = False) -> Path | None:
    """The shared data folder: ``$TORCHPLAN_SHARED``, else ``../shared`` beside the repository.

    Returns ``None`` when it is absent, or raises ``FileNotFoundError`` if ``required``.
    """
    env = os.environ.get("TORCHPLAN_SHARED")
    candidates = [Path(env)] if env else []
    repo_root = Path(__file__).resolve().parent.parent
    candidates += [repo_root.parent / "shared", Path.cwd().parent / "shared"]
    for path in candidates:
        if (path / "data").is_dir():
            return path
    if required:
        tried = ", ".join(str(p) for p in candidates)
        raise FileNotFoundError(
            f"shared data not found (tried {tried}); "
            "set TORCHPLAN_SHARED to the folder holding data/"
        )
    return None
