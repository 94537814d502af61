"""Pinned fixed-seed outputs (``cases.py``): refactors must leave them unchanged.

Floats are compared to 1e-5 relative (other CPUs round matrix products differently); neighbour
indices must match wherever the pinned distances are not tied within that tolerance.
"""

from __future__ import annotations

import pytest
import torch

from .cases import CASES, EXPECTED


@pytest.fixture(scope="module")
def expected() -> dict[str, torch.Tensor]:
    return torch.load(EXPECTED, weights_only=True)


def _tied(dists: torch.Tensor) -> torch.Tensor:
    """Entries whose distance is within tolerance of a neighbour in the same row."""
    close = (dists[:, 1:] - dists[:, :-1]).abs() <= 1e-5 * dists[:, 1:].abs().clamp(min=1)
    tied = torch.zeros_like(dists, dtype=torch.bool)
    tied[:, 1:] |= close
    tied[:, :-1] |= close
    return tied


@pytest.mark.parametrize("case", sorted(CASES))
def test_golden(case, expected):
    got = CASES[case]()
    for key, value in got.items():
        want = expected[key]
        assert value.shape == want.shape and value.dtype == want.dtype, key
        if value.dtype.is_floating_point:
            torch.testing.assert_close(value, want, rtol=1e-5, atol=1e-5, msg=key)
        elif key.endswith("_idx"):
            tied = _tied(expected[key[: -len("idx")] + "dists"])
            assert torch.equal(value[~tied], want[~tied]), key
        else:
            assert torch.equal(value, want), key
