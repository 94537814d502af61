"""Ranking in bfloat16: when it pays (the processor, the data's precision) and how.

Wide tiles (the union scans of high-dimensional data) spend most of their time in one matrix
product per batch. On CPUs with bfloat16 dot-product instructions that product runs several
times faster in bfloat16, so it ranks the columns there and the few best are measured exactly:
the operands are encoded (:func:`bf16_points`, :func:`bf16_queries`) so that their product is
the squared distance itself, and :func:`wide_bf16` keeps a margin of columns beyond those needed
because rounding reorders near ties.
"""

from __future__ import annotations

import torch

from torchplan.knn._select import exact_rows, smallest_k

__all__ = ["bf16_native", "bf16_points", "bf16_precise", "bf16_queries", "wide_bf16"]

# Column groups, then columns, kept beyond those needed before the exact measure: rounding
# reorders near ties.
_MARGIN = 4


def bf16_native(device: torch.device) -> bool:
    """Whether ``device`` is a CPU with bfloat16 dot-product instructions (AVX512-BF16 or AMX),
    where bfloat16 matrix products are several times faster than float32 ones, and torch's CPU
    kernels may use AVX-512 (``ATEN_CPU_CAPABILITY=avx2`` gives the path of CPUs without it)."""
    if device.type != "cpu":
        return False
    try:
        caps = torch.cpu.get_capabilities()
        kernels = torch.backends.cpu.get_cpu_capability()
    except (AttributeError, RuntimeError):
        return False
    return "AVX512" in kernels and bool(caps.get("avx512_bf16") or caps.get("amx_bf16"))


def bf16_precise(x: torch.Tensor, knn_distance: float) -> bool:
    """Whether bfloat16 ranks points ``x`` (N, D) well: it keeps about 3 significant digits of
    |x|^2, so the squared norms it loses (a 2^-8 part of their mean) must be under 2% of the
    squared k-th-neighbour distance."""
    mean_sq = float(x.square().sum(1).mean()) if x.shape[0] else 0.0
    return 2.0**-8 * mean_sq <= 0.02 * knn_distance**2


def bf16_points(xs: torch.Tensor) -> torch.Tensor:
    """(N + 1, D + 1) points with squared norms (the search's ``xs``) -> bfloat16
    (N + 1, D + 4) rows [x, 1, 1, n_hi, n_lo], n_hi + n_lo the squared norm (split so that it
    loses less than the products; the padding row's is inf)."""
    hi, lo = _split(xs[:, -1:])
    one = torch.ones_like(hi)
    return torch.cat([xs[:, :-1].bfloat16(), one, one, hi, lo], 1)


def bf16_queries(q: torch.Tensor) -> torch.Tensor:
    """(..., D) queries -> bfloat16 (..., D + 4) rows [-2 q, n_hi, n_lo, 1, 1], whose product
    with a ``bf16_points`` row is the squared distance."""
    hi, lo = _split(q.square().sum(-1, keepdim=True))
    one = torch.ones_like(hi)
    return torch.cat([(q * -2.0).bfloat16(), hi, lo, one, one], -1)


def _split(v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``v`` as bfloat16 hi + lo (its rounding remainder; 0 where v is inf)."""
    hi = v.bfloat16()
    return hi, torch.where(torch.isinf(v), 0.0, v - hi.to(v.dtype)).bfloat16()


def wide_bf16(
    xs: torch.Tensor,
    xs16: torch.Tensor,
    q: torch.Tensor,
    colpos: torch.Tensor,
    kk: int,
    work: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each tile member's ``kk`` best columns of wide tiles, ranked in bfloat16:
    (NT * T, kk) sorted positions and exact squared distances (inf: none).

    The bfloat16 product of ``bf16_queries`` and ``bf16_points`` rows is the squared
    distance, >= 0 up to rounding: its bit patterns then sort like int16 (the few rounded
    below 0 sort below every positive one), so ``smallest_k`` narrows on int16. Rounding
    can reorder near ties, so ``_MARGIN`` groups and columns more than needed go on to the
    exact measure.

    Args:
        xs: (N + 1, D + 1) the points in the table's order with squared norms, then padding;
            xs16: ``bf16_points(xs)``.
        q: (NT, T, D) the queries; colpos: (NT, C) the positions each tile scans (N: padding).
        work: a buffer of at least NT * T * C float elements (it holds the bfloat16 block).
    """
    nt, tile = q.shape[:2]
    rows = nt * tile
    width = colpos.shape[1]
    lhs = bf16_queries(q)  # (NT, T, D + 4)
    rhs = xs16.index_select(0, colpos.view(-1)).view(nt, width, -1).transpose(1, 2)
    # one product per batch (wide tiles come one or two to a batch): faster than slices of
    # rows, with fewer, larger selections
    vals = work.view(torch.bfloat16)[: rows * width].view(nt, tile, width)
    torch.bmm(lhs, rhs, out=vals)
    keep = min(kk + _MARGIN, width)
    c = smallest_k(vals.view(torch.int16).view(rows, width), keep, sorted=False)[1]
    tile_of = (torch.arange(rows, device=q.device) // tile)[:, None]
    pos = colpos.view(-1)[tile_of * width + c]  # (R, keep)
    # exact, from the points in the table's order (they fit in cache at these sizes)
    dc = exact_rows(xs, pos, q.reshape(rows, -1))
    dc.masked_fill_(pos == xs.shape[0] - 1, float("inf"))  # padding
    d, jc = torch.topk(dc, kk, dim=1, largest=False, sorted=False)
    return pos.gather(1, jc), d
