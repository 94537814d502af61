"""The coordinates every kNN computation works in: the points centred on their median and scaled
by a power of two, with the range in which squared distances cannot overflow.

The matrix-product form of squared distances, ``|x|^2 - 2 q.x``, loses precision as the points
move away from the origin, and its squares overflow long before the coordinates do. Centring on
the coordinate-wise median (robust: one outlier does not move it, where it moves the mean) keeps
the bulk of the data near the origin; scaling by a power of two (exact in floating point) puts
its typical spread near 1, so data in any unit is handled alike. What is left is the data's
dynamic range: coordinates beyond :meth:`Frame.limit` spreads from the median would overflow the
squared distances, and such points are refused with an :class:`~torchplan.errors.InputError`.
Half-precision points are computed in float32 (their squares overflow at 256).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchplan.errors import InputError, NonFiniteError, describe

__all__ = ["Frame", "compute_dtype"]

_SAMPLE = 65536  # points of the median and spread estimates


def compute_dtype(dtype: torch.dtype) -> torch.dtype:
    """The dtype kNN computes in for points of ``dtype``: float32 at least."""
    return torch.promote_types(dtype, torch.float32)


@dataclass(frozen=True)
class Frame:
    """``frame(x) = (x - centre) * scale`` in the compute dtype; distances in the frame are the
    user's times ``scale``.

    Attributes:
        centre: (D,) the coordinate-wise median of (a sample of) the points; 0 on the columns
            that are not to be centred (unit vectors).
        scale: a power of two, 1 / (typical spread of the points around the centre), rounded.
        limit: the largest coordinate magnitude allowed in the frame: squared distances summed
            over the columns stay below the dtype's maximum with a margin of 16.
        out_dtype: the dtype of the user's points (distances are returned in it).
    """

    centre: torch.Tensor
    scale: float
    limit: float
    out_dtype: torch.dtype

    @classmethod
    def fit(
        cls, x: torch.Tensor, name: str, *, centred: torch.Tensor | None = None, seed: int = 0
    ) -> tuple[Frame, torch.Tensor]:
        """The frame of points ``x`` (N, D) and ``x`` in it; raises InputError naming ``name``
        where the points' spread exceeds the frame's limit. ``centred`` (D,) bool: the columns
        to centre (all when None). A few host syncs (build time)."""
        n, dim = x.shape
        work = x.to(compute_dtype(x.dtype))
        if n > _SAMPLE:
            gen = torch.Generator().manual_seed(seed + 2203)
            pick = torch.randperm(n, generator=gen)[:_SAMPLE].to(x.device)
            sample = work[pick]
        else:
            sample = work
        centre = sample.median(0).values
        if centred is not None:
            centre = torch.where(centred.to(x.device), centre, 0.0)
        spread = (sample - centre).abs().amax(1)  # per point, its largest offset
        typical = float(spread.median())
        reach = float((work - centre).abs().amax()) if n else 0.0
        if not math.isfinite(reach):
            raise NonFiniteError(
                f"{name}: coordinates overflow {work.dtype} when centred on their median "
                f"({describe(x)}); pass float64 points"
            )
        if typical <= 0.0:  # most points on the centre: the largest offset sets the unit,
            # else (all points equal) the centre's own magnitude, so that queries near tiny
            # coordinates keep normal (not subnormal) squared distances
            size = float(centre.abs().amax()) if centre.numel() else 0.0
            typical = reach if reach > 0.0 else (size if size > 0.0 else 1.0)
        finfo = torch.finfo(work.dtype)
        top = math.frexp(finfo.max)[1] - 2  # the scale itself must be finite in the dtype
        scale = 2.0 ** min(top, max(-top, -round(math.log2(typical))))
        limit = math.sqrt(finfo.max / (16.0 * (dim + 4)))
        frame = cls(centre, scale, limit, x.dtype)
        frame._check_range(reach, typical, name)
        if math.sqrt(dim) * 2.0 * reach >= torch.finfo(x.dtype).max:
            raise InputError(
                f"{name}: coordinates reach {reach:.3g} from their median; distances between "
                f"such points overflow {x.dtype} ({describe(x)})"
            )
        return frame, (work - centre) * scale

    def _check_range(self, reach: float, typical: float, name: str) -> None:
        if reach * self.scale > self.limit:
            raise InputError(
                f"{name}: coordinates reach {reach:.3g} from the points' median while half the "
                f"points lie within {typical:.3g} of it; beyond {self.limit / self.scale:.3g} "
                f"squared distances overflow {compute_dtype(self.out_dtype)}: pass float64 "
                "points, or leave the outliers out"
            )

    def apply(self, q: torch.Tensor, name: str) -> torch.Tensor:
        """Queries ``q`` (Q, D) in the frame; raises InputError (naming ``name``) for non-finite
        values or values beyond the frame's limit. One host sync."""
        out = (q.to(self.centre.dtype) - self.centre) * self.scale
        if out.numel():
            reach = float(out.abs().amax())
            if not math.isfinite(reach):
                if not bool(torch.isfinite(q).all()):
                    bad = int((~torch.isfinite(q)).sum())
                    raise NonFiniteError(
                        f"{name}: expected finite values, got {bad} NaN/inf in {describe(q)}"
                    )
                reach = math.inf
            if reach > self.limit:
                raise InputError(
                    f"{name}: values reach {reach / self.scale:.3g} from the indexed points' "
                    f"median; beyond {self.limit / self.scale:.3g} squared distances overflow "
                    f"{self.centre.dtype} ({describe(q)})"
                )
        return out

    def to(self, device: torch.device | str) -> Frame:
        return Frame(self.centre.to(device), self.scale, self.limit, self.out_dtype)
