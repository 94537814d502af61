"""Counter-based random numbers: a pure function of (seed, stream, index, coordinate).

The paper draws each GPU thread's samples from its own MD5-based generator, so a sample does not
depend on which thread made it. We go one step further: sample ``i`` of stream ``s`` under seed
``seed`` is a hash of ``(seed, s, i, coordinate)``. The roadmap is therefore the same however the
samples are split into batches, rounds or devices, and growing a roadmap from 10k to 20k samples
keeps the first 10k.

The hash is MurmurHash3's 32-bit mixing (its block step on each 32-bit word of the counter, then
its finaliser), computed in int64 with every product kept below 2**63 so it is exact and identical
on every device.
"""

from __future__ import annotations

import torch

__all__ = ["hash_uniform"]

_MASK32 = 0xFFFFFFFF
_C1 = 0xCC9E2D51
_C2 = 0x1B873593


def _mul32(x: torch.Tensor, c: int) -> torch.Tensor:
    """``(x * c) mod 2**32`` for x, c < 2**32, without int64 overflow (c split in 16-bit halves)."""
    lo, hi = c & 0xFFFF, c >> 16
    return (x * lo + (((x * hi) & 0xFFFF) << 16)) & _MASK32


def _rotl32(x: torch.Tensor, r: int) -> torch.Tensor:
    return ((x << r) & _MASK32) | (x >> (32 - r))


def _mix_word(h: torch.Tensor, word: torch.Tensor) -> torch.Tensor:
    k = _rotl32(_mul32(word & _MASK32, _C1), 15)
    h = h ^ _mul32(k, _C2)
    h = _rotl32(h, 13)
    return (h * 5 + 0xE6546B64) & _MASK32


def _finalise(h: torch.Tensor) -> torch.Tensor:
    h = h ^ (h >> 16)
    h = _mul32(h, 0x85EBCA6B)
    h = h ^ (h >> 13)
    h = _mul32(h, 0xC2B2AE35)
    return h ^ (h >> 16)


def hash_uniform(
    seed: int,
    index: torch.Tensor,
    dims: int,
    *,
    stream: int = 0,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Uniform numbers in [0, 1), one row per counter: a pure function of its arguments.

    Args:
        seed: any Python int (its low 64 bits are used).
        index: (N,) int64 counters (non-negative), e.g. the global sample numbers.
        dims: number of coordinates per row.
        stream: a separate sequence under the same seed (sampling, shortcutting, ...).
        dtype: floating dtype of the result.

    Returns:
        (N, dims) tensor on ``index.device``. Values carry 24 random bits (32 for float64) and
        are strictly below 1.

    Each row's counter is hashed once (all four 32-bit words of seed, stream and index); the
    coordinates of a row are then the finaliser applied to a Weyl sequence started at that hash,
    which keeps the per-number cost to about twenty integer operations.
    """
    if index.dim() != 1:
        raise ValueError(f"hash_uniform(index): expected shape (N,), got {tuple(index.shape)}")
    seed &= (1 << 64) - 1
    idx = index.to(torch.int64)
    h = torch.full_like(idx, (seed ^ (seed >> 32)) & _MASK32)
    for word in (seed & _MASK32, stream & _MASK32):
        h = _mix_word(h, torch.full_like(idx, word))
    h = _mix_word(_mix_word(h, idx & _MASK32), idx >> 32)
    h = _finalise(h ^ 16)
    coord = torch.arange(1, dims + 1, device=index.device, dtype=torch.int64)
    h = _finalise((h[:, None] + coord[None, :] * 0x9E3779B9) & _MASK32)
    if dtype == torch.float64:
        return h.to(torch.float64) * (1.0 / 4294967296.0)
    return ((h >> 8).to(torch.float32) * (1.0 / 16777216.0)).to(dtype)
