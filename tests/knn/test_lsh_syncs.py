"""Host syncs of LSH all-kNN, counted on the CPU."""

from __future__ import annotations

import pytest
import torch

from torchplan._sync import count_syncs
from torchplan.knn.lsh import LSHIndex


def _all_knn_counts(n: int):
    x = torch.rand(n, 7, generator=torch.Generator().manual_seed(0))
    index = LSHIndex(x)
    with count_syncs() as counts:
        index.all_knn(15)
    return counts


@pytest.mark.xfail(
    strict=True,
    reason="syncs and launches grow with N: 14 syncs / 652 launches at 10k, 18 / 5310 at 100k "
    "(4 syncs per query chunk: widths.tolist, a probe count read, nonzero, a mask index; the "
    "launches of the Python loop over tiles)",
)
def test_all_knn_syncs_do_not_grow_with_points():
    small, large = _all_knn_counts(10_000), _all_knn_counts(100_000)
    assert large.syncs == small.syncs, f"10k: {small}; 100k: {large}"
    assert large.launches <= 2 * small.launches, f"10k: {small}; 100k: {large}"
