"""Errors of the robot model: each an :class:`~torchplan.errors.InputError` (a ``ValueError``).

Shape, dtype, device and NaN problems in configurations raise the generic classes of
:mod:`torchplan.errors` (``ShapeError``, ``DTypeError``, ``DeviceError``, ``NonFiniteError``).
"""

from __future__ import annotations

from torchplan.errors import InputError

__all__ = ["MeshError", "SphereSpecError", "URDFError", "UnknownLinkError"]


class URDFError(InputError):
    """A URDF (or SRDF) file is missing, does not parse, or uses what torchplan cannot model."""


class MeshError(InputError):
    """A collision mesh is missing or cannot be read."""


class UnknownLinkError(InputError):
    """A sphere spec, SRDF or argument names a link the robot does not have."""


class SphereSpecError(InputError):
    """A sphere file or sphere tensor is malformed (missing keys, negative radius, ...)."""
