"""Ragged segments as flat tensors: the one expansion of per-segment counts into slots."""

from __future__ import annotations

import torch

__all__ = ["segments"]


def segments(counts: torch.Tensor, total: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Slots of segments laid end to end: counts (n,) int64 >= 0 -> owner (T,), within (T,).

    Slot t belongs to segment ``owner[t]`` and is its ``within[t]``-th slot; T = counts.sum().
    ``total``: T when the caller knows it (otherwise one host sync reads it).
    """
    if total is None:
        total = int(counts.sum())
    dev = counts.device
    owner = torch.repeat_interleave(
        torch.arange(counts.numel(), device=dev), counts, output_size=total
    )
    within = torch.arange(total, device=dev) - (torch.cumsum(counts, 0) - counts)[owner]
    return owner, within
