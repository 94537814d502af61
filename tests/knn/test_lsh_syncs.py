"""Host syncs and kernel launches of LSH all-kNN, counted on the CPU."""

from __future__ import annotations

import math

import torch

from torchplan._sync import count_syncs
from torchplan.knn.lsh import LSHIndex

# Per query chunk and table: one read of the probed cells' sizes, one of the tiles' widths
# (the plan of the batches of tiles).
SYNCS_PER_CHUNK = 2
# Per query chunk and table: the probes' windows and the batches of tiles, a fixed number of
# launches each; on the CPU a batch is cache-sized (BLOCK_BYTES), so a chunk takes a few dozen.
LAUNCHES_PER_CHUNK = 3000


def _all_knn_counts(n: int):
    x = torch.rand(n, 7, generator=torch.Generator().manual_seed(0))
    index = LSHIndex(x)
    with count_syncs() as counts:
        index.all_knn(15)
    chunks = math.ceil(n / index.chunk_size(15)) * len(index.tables)
    return counts, chunks


def test_all_knn_syncs_are_a_fixed_number_per_chunk():
    (small, small_chunks), (large, large_chunks) = _all_knn_counts(10_000), _all_knn_counts(100_000)
    assert large_chunks > small_chunks, (small_chunks, large_chunks)
    # the per-call part (the reverse neighbours' merge) does not grow with N
    fixed = small.syncs - SYNCS_PER_CHUNK * small_chunks
    assert large.syncs <= fixed + SYNCS_PER_CHUNK * large_chunks, f"10k: {small}; 100k: {large}"
    assert large.launches <= LAUNCHES_PER_CHUNK * large_chunks, f"100k: {large}"
    assert small.launches <= LAUNCHES_PER_CHUNK * small_chunks, f"10k: {small}"
