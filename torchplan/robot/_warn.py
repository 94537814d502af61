"""Warnings about robot inputs the user should act on, logged to the ``torchplan`` logger too."""

from __future__ import annotations

import inspect
import logging
import warnings
from pathlib import Path

__all__ = ["warn_user"]

_LOG = logging.getLogger("torchplan")
_PACKAGE = Path(__file__).resolve().parents[1]


def _outside_stacklevel() -> int:
    """The ``stacklevel`` of the innermost caller outside the torchplan package, so the warning
    points at the user's line, however deep the library call was."""
    level, frame = 1, inspect.currentframe()
    try:
        while frame is not None:
            if _PACKAGE not in Path(frame.f_code.co_filename).resolve().parents:
                return level - 1
            frame, level = frame.f_back, level + 1
        return level - 1
    finally:
        del frame


def warn_user(message: str) -> None:
    """``warnings.warn(message)`` at the user's call site, and a warning on the log."""
    _LOG.warning(message)
    warnings.warn(message, UserWarning, stacklevel=max(1, _outside_stacklevel()))
