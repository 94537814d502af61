"""Candidate lists of the LSH search: the k smallest of wide rows, exact re-ranking, merging.

A tile's distances are ranked in the matrix-product form ``|b|^2 - 2 a.b`` (one product per
batch of tiles) and only the few columns kept are measured exactly. :func:`smallest_k` narrows a
wide row through its column groups' minima before ``topk``. Lists of successive tables are
merged without duplicates; all-kNN lists then take in their reverse neighbours
(:func:`add_reverse`).
"""

from __future__ import annotations

import torch

__all__ = [
    "BATCH_BYTES",
    "BLOCK_BYTES",
    "GROUP",
    "add_reverse",
    "drop_self",
    "exact_rows",
    "group_columns",
    "merge",
    "narrows",
    "pad64",
    "plan_batches",
    "smallest_k",
    "tile_float",
]

GROUP = 8  # smallest_k's column groups
# One block of exact distances: a few MB, so that it is still in cache while it is selected.
BLOCK_BYTES = 24 << 20
# One batch of tiles' distances in the LSH search off the CPU (on CPUs: BLOCK_BYTES): large,
# so that a chunk of queries takes few batches, each a fixed number of kernel launches.
BATCH_BYTES = 64 << 20
_SLICE_BYTES = 4 << 20  # the row slices of a wide tile (see tile_float)
_PAIRWISE_UP_TO = 64  # merge compares ids pairwise up to this k, sorts them above


def smallest_k(
    d: torch.Tensor,
    k: int,
    group: int = GROUP,
    *,
    sorted: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The k smallest entries of each row of ``d`` (R, W): values and column indices,
    ascending (in no particular order with ``sorted=False``).

    Same result as ``torch.topk(d, k, largest=False)``, faster on wide rows: the k smallest
    entries lie in the k column groups with the smallest minima, so one cheap pass of group
    minima narrows the search to k * group entries. Group j holds the columns j, j + w/group,
    j + 2 w/group, ...: the minima are then elementwise (vectorised) minima of ``group``
    contiguous slices.
    """
    r, w = d.shape
    if not narrows(w, k, group):
        return torch.topk(d, k, dim=1, largest=False, sorted=sorted)
    ng = w // group
    mins = d.view(r, group, ng).amin(1)
    # the same narrowing on the minima, while they are wide; only the set of groups matters
    gi = smallest_k(mins, k, group, sorted=False)[1]
    cols = group_columns(gi, ng, group)
    v, j = torch.topk(d.gather(1, cols), k, dim=1, largest=False, sorted=sorted)
    return v, cols.gather(1, j)


def narrows(width: int, k: int, group: int) -> bool:
    """Whether rows of ``width`` are worth narrowing to their k best column groups first."""
    return width % group == 0 and width >= 4 * k * group


def group_columns(gi: torch.Tensor, ng: int, group: int) -> torch.Tensor:
    """(R, k) group ids -> (R, k * group) their columns (group j: j, j + ng, j + 2 ng, ...)."""
    return (gi[:, :, None] + torch.arange(group, device=gi.device) * ng).flatten(1)


def exact_rows(table: torch.Tensor, at: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """(R, C) exact squared distances from queries a (R, D) to the rows ``at`` (R, C) of
    ``table`` (N', D + 1: points, then a column it ignores). One index_select of whole rows,
    which is faster than indexing a 3-D block by (tile, column) pairs."""
    rows = table.index_select(0, at.view(-1)).view(*at.shape, -1)[..., :-1]
    return (rows - a[:, None, :]).square_().sum(-1)


def tile_float(
    xs: torch.Tensor,
    q: torch.Tensor,
    colpos: torch.Tensor,
    kk: int,
    work: torch.Tensor,
    *,
    wide: bool,
    centre: bool,
    home: torch.Tensor | None = None,
    bpos: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each tile member's ``kk`` best columns, ranked in the points' dtype: (NT * T, kk) sorted
    positions and exact squared distances (inf: none).

    Args:
        xs: (N + 1, D + 1) the points in the table's order with their squared norms, then a
            padding row of norm inf.
        q: (NT, T, D) the queries; colpos: (NT, C) the positions each tile scans (N: padding).
        work: a buffer of at least NT * T * C elements for the distance block.
        wide: compute each tile in row slices of ``_SLICE_BYTES``, each reduced to its group
            minima while in cache, then measure the best groups' columns exactly.
        centre: rank each tile's columns in coordinates centred on its members' median
            (float precision far from the origin; the median, so that an outlier among the
            members does not take the others' precision). The kept columns are measured in
            the points' own coordinates either way.
        home: (NT, T) each member's own bucket for the paper's scheme (only that bucket is
            scanned), with ``bpos`` (N,) the bucket of each sorted position; None otherwise.
    """
    nt, tile = q.shape[:2]
    width = colpos.shape[1]
    n_pts = xs.shape[0] - 1
    inf = float("inf")
    tile_of = (torch.arange(nt * tile, device=q.device) // tile)[:, None]
    b = xs.index_select(0, colpos.view(-1)).view(nt, width, -1)  # (NT, C, D + 1)
    # exact distances of kept columns from the tile's rows (in cache; a gather of the
    # points in their original order misses it at a million points)
    rows_of = b.view(-1, b.shape[-1])
    a = q  # (NT, T, D)
    if centre:  # distances of nearby points, ranked near the origin
        centre_row = a.median(1, keepdim=True).values
        a = a - centre_row
        pts = b[..., :-1] - centre_row
        b = torch.cat([pts, pts.square().sum(-1, keepdim=True)], -1)
        b[..., -1].masked_fill_(colpos == n_pts, inf)
    # [-2a, 1] . [b, |b|^2] = |b|^2 - 2 a.b ranks a row's columns like |a - b|^2 in one
    # matrix product; the k kept are then measured exactly.
    a_aug = torch.cat([a * -2.0, torch.ones_like(a[..., :1])], -1)
    bt = b.transpose(1, 2)
    if home is not None:  # the paper's scheme: only the query's own bucket
        bpos = torch.cat([bpos, bpos.new_full((1,), -2)])  # padding: no bucket
        col_bucket = bpos[colpos][:, None, :]
    if wide:
        ng = width // GROUP
        mins = a.new_empty(nt, tile, ng)
        step = max(1, _SLICE_BYTES // (width * work.element_size()))
        for ti in range(nt):
            for r0 in range(0, tile, step):
                m = mins[ti, r0 : r0 + step]
                part = work[: m.shape[0] * width].view(m.shape[0], width)
                torch.mm(a_aug[ti, r0 : r0 + step], bt[ti], out=part)
                if home is not None:
                    part.masked_fill_(col_bucket[ti] != home[ti, r0 : r0 + step, None], inf)
                torch.amin(part.view(m.shape[0], GROUP, ng), 1, out=m)
        gi = smallest_k(mins.view(nt * tile, ng), kk, sorted=False)[1]
        flat = tile_of * width + group_columns(gi, ng, GROUP)  # (R, C') in (NT * C)
        dc = exact_rows(rows_of, flat, q.reshape(nt * tile, -1))
        skip = colpos.view(-1)[flat] == n_pts  # padding
        if home is not None:
            skip |= col_bucket.view(-1)[flat] != home.reshape(-1, 1)
        dc.masked_fill_(skip, inf)
        d, jc = torch.topk(dc, kk, dim=1, largest=False, sorted=False)
        flat = flat.gather(1, jc)
    else:
        d2 = work[: nt * tile * width].view(nt, tile, width)  # the reused buffer
        torch.bmm(a_aug, bt, out=d2)
        if home is not None:
            d2.masked_fill_(col_bucket != home[:, :, None], inf)
        d, j = smallest_k(d2.view(nt * tile, width), kk)
        flat = tile_of * width + j
        d = torch.where(torch.isinf(d), inf, exact_rows(rows_of, flat, q.reshape(nt * tile, -1)))
    return colpos.view(-1)[flat], d


def drop_self(
    idx: torch.Tensor, d: torch.Tensor, self_ids: torch.Tensor, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Remove each row's own id from its (R, k + 1) sorted candidates, keeping k."""
    is_self = idx == self_ids[:, None]
    # the first position at or after which entries shift left by one; rows without
    # themselves lose their last entry instead
    cut = torch.where(is_self.any(1), is_self.to(torch.int8).argmax(1), idx.shape[1] - 1)
    col = torch.arange(min(k, idx.shape[1] - 1), device=idx.device)
    src = col + (col[None, :] >= cut[:, None])
    return idx.gather(1, src), d.gather(1, src)


def merge(
    d0: torch.Tensor, i0: torch.Tensor, d1: torch.Tensor, i1: torch.Tensor, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Merge two (Q, k) candidate lists (each duplicate-free) into the k best distinct.

    Repeats are found by comparing every pair for small k, by one sort of the ids for large k
    (the pairs' (Q, k, k) block would outgrow memory)."""
    d = torch.cat([d0, d1], 1)
    i = torch.cat([i0, i1], 1)
    if k <= _PAIRWISE_UP_TO:
        dup = ((i1[:, :, None] == i0[:, None, :]) & (i1[:, :, None] >= 0)).any(-1)
        d[:, k:].masked_fill_(dup, float("inf"))
    else:
        srt, order = torch.sort(i, 1)
        repeat = (srt[:, 1:] == srt[:, :-1]) & (srt[:, 1:] >= 0)
        d.scatter_(1, order[:, 1:], torch.where(repeat, float("inf"), d.gather(1, order[:, 1:])))
    best, j = torch.topk(d, k, dim=1, largest=False, sorted=False)
    return best, torch.where(torch.isinf(best), -1, i.gather(1, j))


def add_reverse(d2: torch.Tensor, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """All-kNN lists (N, k) of squared distances and ids (-1: none) -> new lists where each row
    i also has the rows j that list i as candidates (at the distance j measured), the k best
    of both kept (in no particular order).

    Only pairs listed one way can add anything, and only where nearer than the row's worst: one
    sort of the pairs' unordered keys finds the pairs listed both ways; the rest, nearer than
    the worst of the row they would join, are ordered by (row, distance) and merged into their
    rows (at most k per row can enter). One host sync (the count of such pairs).
    """
    n, k = idx.shape
    dev = idx.device
    row = torch.arange(n, device=dev)[:, None]
    # unordered pair keys; padding (-1) gets -n + row, below every pair and never useful
    pair = torch.minimum(row, idx) * n + torch.maximum(row, idx)
    srt, order = torch.sort(pair.view(-1))
    twice = srt[1:] == srt[:-1]
    both = torch.zeros(n * k, dtype=torch.bool, device=dev)
    both[order[1:][twice]] = True
    both[order[:-1][twice]] = True
    flat = idx.reshape(-1)
    d_flat = d2.reshape(-1)
    worst = d2.amax(1)  # inf for short rows
    useful = (d_flat < worst[flat.clamp(min=0)]).logical_and_(flat >= 0).logical_and_(~both)
    cand = torch.nonzero(useful).squeeze(1)  # the host sync
    out_d, out_i = d2.clone(), idx.clone()
    if cand.numel() == 0:
        return out_d, out_i
    dst, dist = flat[cand], d_flat[cand]
    src = torch.div(cand, k, rounding_mode="floor")
    # (row, distance) order: the distance's float32 bits sort like it, as it is >= 0
    bits = dist.to(torch.float32).view(torch.int32).to(torch.int64)
    by = torch.sort((dst << 32) | bits).indices
    dst, src, dist = dst[by], src[by], dist[by]
    rows, inverse, count = torch.unique_consecutive(dst, return_inverse=True, return_counts=True)
    first = torch.cumsum(count, 0) - count
    rank = torch.arange(dst.numel(), device=dev) - first[inverse]
    keep = rank < k
    rev_i = idx.new_full((rows.numel(), k), -1)
    rev_d = d2.new_full((rows.numel(), k), float("inf"))
    rev_i[inverse[keep], rank[keep]] = src[keep]
    rev_d[inverse[keep], rank[keep]] = dist[keep]
    both_d = torch.cat([d2[rows], rev_d], 1)
    best, j = torch.topk(both_d, k, dim=1, largest=False, sorted=False)
    out_d[rows] = best
    out_i[rows] = torch.where(torch.isinf(best), -1, torch.cat([idx[rows], rev_i], 1).gather(1, j))
    return out_d, out_i


def pad64(width: int) -> int:
    """``width`` rounded up to a multiple of 64 (a tile's padded column count)."""
    return -(-width // 64) * 64


def plan_batches(widths: list[int], budget_cols: int) -> list[tuple[int, int]]:
    """Split tiles sorted by width into batches: each batch pads to its widest tile, so keep
    widths within a factor 2 (few, large batches) and the padded size within the budget."""
    batches = []
    lo, n = 0, len(widths)
    while lo < n and widths[lo] == 0:
        lo += 1
    while lo < n:
        hi = lo + 1
        limit = max(widths[lo] * 2.0, widths[lo] + 64)
        while hi < n and widths[hi] <= limit and (hi + 1 - lo) * widths[hi] <= budget_cols:
            hi += 1
        batches.append((lo, hi))
        lo = hi
    return batches
