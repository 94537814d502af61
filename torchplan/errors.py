"""Errors raised by torchplan, and the input checks that raise them.

Every user-facing error is a subclass of :class:`InputError`, itself a ``ValueError``, so callers
can catch either. Messages name the argument, say what was given (shape, dtype, device) and what
was expected, e.g.::

    LSHIndex(points): expected a floating tensor of shape (N, D), got shape (5,), int64, cpu

The ``check_*`` helpers are used at public entry points only; internal code trusts its inputs.
A feature whose optional package is not installed raises :class:`MissingDependencyError` (a
``ModuleNotFoundError``) naming the extra that installs it.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = [
    "MAX_COORDINATE",
    "BudgetExceeded",
    "BuildError",
    "CuckooBuildError",
    "DTypeError",
    "DeviceError",
    "InputError",
    "MeshError",
    "MissingDependencyError",
    "NonFiniteError",
    "ProblemError",
    "SceneError",
    "ShapeError",
    "SphereSpecError",
    "TorchplanError",
    "URDFError",
    "UnknownLinkError",
    "check_coordinates",
    "check_device",
    "check_finite",
    "check_positive_int",
    "check_tensor",
    "describe",
]


class TorchplanError(Exception):
    """Base class of every error torchplan raises on purpose."""


class InputError(TorchplanError, ValueError):
    """An argument has the wrong shape, dtype, device or value."""


class ShapeError(InputError):
    """An argument has the wrong rank or size."""


class DTypeError(InputError):
    """An argument has the wrong dtype (integer points, say)."""


class DeviceError(InputError):
    """Arguments that must share a device do not."""


class NonFiniteError(InputError):
    """An argument holds NaN or infinite values."""


class URDFError(InputError):
    """A URDF (or SRDF) file is missing, does not parse, or uses what torchplan cannot model."""


class MeshError(InputError):
    """A collision mesh is missing or cannot be read."""


class UnknownLinkError(InputError):
    """A sphere spec, SRDF or argument names a link the robot does not have."""


class SphereSpecError(InputError):
    """A sphere file or sphere tensor is malformed (missing keys, negative radius, ...)."""


class SceneError(InputError):
    """A scene or request file is missing, does not parse, or holds something unsupported."""


class ProblemError(InputError):
    """A problem name is unknown or a problem file is missing or malformed."""


class MissingDependencyError(TorchplanError, ModuleNotFoundError):
    """An optional package is not installed; the message names the extra that installs it.

    A ``ModuleNotFoundError`` (so an ``ImportError``), with ``module`` (what was imported) and
    ``extra`` (the torchplan extra that brings it, or None).
    """

    def __init__(self, message: str, *, module: str, extra: str | None) -> None:
        super().__init__(message, name=module.split(".")[0])
        self.module = module
        self.extra = extra


class BudgetExceeded(TorchplanError):
    """Raised inside the planners when the time limit passes mid-way; never escapes them."""


class BuildError(TorchplanError, RuntimeError):
    """A data structure could not be built within its bounds."""


class CuckooBuildError(BuildError):
    """The cuckoo table could not place every key after its rebuilds (numbers in the message)."""


def describe(x: object) -> str:
    """``'shape (5, 3), float32, cpu'`` for a tensor, the type name otherwise."""
    if isinstance(x, torch.Tensor):
        dtype = str(x.dtype).removeprefix("torch.")
        return f"shape {tuple(x.shape)}, {dtype}, {x.device}"
    return f"a {type(x).__module__}.{type(x).__qualname__}"


def _shape_text(shape: Sequence[int | str | None]) -> str:
    parts = [str(s) if s is not None else "*" for s in shape]
    return "(" + ", ".join(parts) + ("," if len(parts) == 1 else "") + ")"


def check_tensor(
    x: object,
    name: str,
    *,
    shape: Sequence[int | str | None] | None = None,
    floating: bool | None = None,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
    min_size: dict[int, int] | None = None,
) -> torch.Tensor:
    """Check that ``x`` is a tensor of the expected form and return it.

    ``shape`` lists the expected sizes: an int must match, a string (``"N"``) or ``None`` matches
    any size; its length fixes the rank. ``floating=True`` requires a floating dtype, ``False`` an
    integer one. ``min_size`` maps a dimension to its smallest allowed size. ``name`` is the text
    used in the message, e.g. ``"LSHIndex(points)"``.
    """
    expected = "a tensor"
    if floating is True:
        expected = "a floating tensor"
    elif floating is False:
        expected = "an integer tensor"
    if dtype is not None:
        expected = f"a {str(dtype).removeprefix('torch.')} tensor"
    if shape is not None:
        expected += f" of shape {_shape_text(shape)}"
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{name}: expected {expected}, got {describe(x)}")
    if shape is not None:
        ok = x.dim() == len(shape) and all(
            not isinstance(s, int) or x.shape[i] == s for i, s in enumerate(shape)
        )
        if not ok:
            raise ShapeError(f"{name}: expected {expected}, got {describe(x)}")
    if floating is True and not x.is_floating_point():
        raise DTypeError(f"{name}: expected {expected}, got {describe(x)}")
    if floating is False and (x.is_floating_point() or x.is_complex() or x.dtype == torch.bool):
        raise DTypeError(f"{name}: expected {expected}, got {describe(x)}")
    if dtype is not None and x.dtype != dtype:
        raise DTypeError(f"{name}: expected {expected}, got {describe(x)}")
    if device is not None and x.device != torch.device(device):
        raise DeviceError(f"{name}: expected a tensor on {torch.device(device)}, got {describe(x)}")
    for dim, least in (min_size or {}).items():
        if x.shape[dim] < least:
            raise ShapeError(
                f"{name}: expected size >= {least} in dimension {dim}, got {describe(x)}"
            )
    return x


def check_finite(x: torch.Tensor, name: str) -> torch.Tensor:
    """Raise :class:`NonFiniteError` if ``x`` holds NaN or inf (one host sync)."""
    if x.numel() and not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise NonFiniteError(f"{name}: expected finite values, got {bad} NaN/inf in {describe(x)}")
    return x


MAX_COORDINATE = 1e9
"""Largest magnitude accepted for a coordinate or size: squares of larger values overflow
float32 (3.4e38) in distance computations, which would turn collisions into NaN."""


def check_coordinates(x: torch.Tensor, name: str) -> torch.Tensor:
    """Raise :class:`NonFiniteError` unless every value of ``x`` is finite and within
    :data:`MAX_COORDINATE` in magnitude, in ``x``'s own dtype (one host sync)."""
    check_finite(x, name)
    if x.numel() and bool((x.abs() > MAX_COORDINATE).any()):
        raise NonFiniteError(
            f"{name}: values up to {x.abs().max().item():.3g} in magnitude; expected at most "
            f"{MAX_COORDINATE:.0e} (larger values overflow float32 distance arithmetic)"
        )
    return x


def check_device(x: torch.Tensor, name: str, device: torch.device) -> torch.Tensor:
    """Raise :class:`DeviceError` unless ``x`` is on ``device``."""
    if x.device != device:
        raise DeviceError(f"{name}: expected a tensor on {device}, got {describe(x)}")
    return x


def check_positive_int(value: object, name: str, *, upper: int | None = None) -> int:
    """Return ``value`` as an int if it is an integer in ``[1, upper]``, else raise InputError."""
    if isinstance(value, bool) or not isinstance(value, int):
        try:
            import numpy as np

            if isinstance(value, np.integer):
                value = int(value)
        except ImportError:  # pragma: no cover
            pass
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{name}: expected a positive int, got {value!r}")
    if value <= 0:
        raise InputError(f"{name}: expected a positive int, got {value}")
    if upper is not None and value > upper:
        raise InputError(f"{name}: expected an int in [1, {upper}], got {value}")
    return value
