"""Multi-probe LSH (Lv et al., VLDB 2007) and the windows each tile of queries scans.

A query probes its own cell and the ``num_probes`` neighbouring cells most likely to hold near
points, ranked by the distance of its projections to the cell boundaries it would cross; a fixed
template over the query's sorted boundary distances gives every query its probe set in batched
ops (:func:`probe_codes`). A tile of queries consecutive in a table's order scans the union of
its members' probed cells, each distinct cell once, in a window of at most ``bucket_budget``
points (:func:`tile_probes`): the part nearest the member that probed it where a bucket is
overfull, and for prism cells the part within reach of the tile along the axis.
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache

import torch

from torchplan.knn._table import Table, prism_tile_key
from torchplan.knn.hashing import morton_keys, universal_hash

__all__ = ["probe_codes", "resolve", "table_order", "template", "tile_probes"]

_NO_KEY = torch.iinfo(torch.int64).max  # marks probes of cells outside the indexed range
# Tiles find their distinct probed cells by a presence map over (tile, code) where one-word
# codes span at most _MAP_SPAN times the probes of a tile, else by a sort of those probes.
_MAP_SPAN = 4


@lru_cache(maxsize=64)
def template(m: int, count: int) -> torch.Tensor:
    """Perturbation sets over the 2M boundary distances sorted ascending, best expected first.

    Position j < M is the j-th smallest distance; position 2M-1-j belongs to the same
    coordinate (the distances to its two boundaries add up to 1), so a set may not hold both.
    Expected squared distances follow Lv et al.: the j-th smallest is about (j+1) / (2(M+1)).
    Returns an (S, 2M) 0/1 float64 indicator matrix of the ``count`` best sets.
    """
    expected = [(j + 1) / (2 * (m + 1)) for j in range(m)]
    expected += [1 - expected[2 * m - 1 - j] for j in range(m, 2 * m)]
    sets: list[tuple[float, tuple[int, ...]]] = []
    for size in range(1, m + 1):
        # the cheapest set of this size uses the smallest distances; stop once it cannot enter
        if len(sets) >= count and sum(e * e for e in expected[:size]) > sets[count - 1][0]:
            break
        for comb in itertools.combinations(range(2 * m), size):
            if not any(2 * m - 1 - a in comb for a in comb):
                sets.append((sum(expected[a] ** 2 for a in comb), comb))
        sets.sort()
        sets = sets[:count]
    table = torch.zeros(len(sets), 2 * m, dtype=torch.float64)
    for i, (_, comb) in enumerate(sets):
        table[i, list(comb)] = 1.0
    return table


@lru_cache(maxsize=64)
def _levels(m: int, count: int, device: torch.device) -> tuple[torch.Tensor, tuple]:
    """``template(m, count)`` on ``device``, and its sets by size: per size, (ids, parent,
    last) — set ``ids[i]`` is set ``parent[i]`` plus the sorted side ``last[i]``, sets counted
    from 1 (0: the home cell, the parent of single sides). Every subset of a template set
    scores lower, so it is in the template too. Cached per device: no host-to-device copy per
    search."""
    tmpl = template(m, count)
    sets = [tuple(torch.nonzero(row).squeeze(1).tolist()) for row in tmpl]
    where = {s: i for i, s in enumerate(sets)}
    out = []
    for size in range(1, max(map(len, sets)) + 1):
        ids = [i for i, s in enumerate(sets) if len(s) == size]
        parent = [1 + where[sets[i][:-1]] if size > 1 else 0 for i in ids]
        last = [sets[i][-1] for i in ids]
        ids = [1 + i for i in ids]
        out.append(
            tuple(torch.tensor(v, dtype=torch.int64, device=device) for v in (ids, parent, last))
        )
    return tmpl.to(device), tuple(out)


def _set_sums(side: torch.Tensor, levels, home: torch.Tensor, combine) -> torch.Tensor:
    """``home`` and, for each template set, ``combine`` of ``home`` and of the set's sides'
    values: (2M, Q) sides, (Q,) home -> (1 + P, Q); combine: add, or logical and. Rows are
    probes, so every step copies whole rows."""
    out = side.new_empty(1 + sum(lv[0].numel() for lv in levels), side.shape[1])
    for size, (ids, parent, last) in enumerate(levels):
        v = side[last]
        out[ids] = combine(out[parent], v) if size else v
    out[1:] = combine(out[1:], home)
    out[0] = home
    return out


def probe_codes(
    t: Table, q: torch.Tensor, num_probes: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Exact codes, keys and in-range flags of each query's own cell and its probes.

    Query-directed multi-probe (Lv et al. 2007): a probe moves some p-stable coordinates of
    ``g`` by -1 or +1; its score is the sum of squared distances (in units of W) from the
    query's projections to the boundaries it crosses, and each query takes its ``num_probes``
    best. The probes follow a fixed template over the query's *sorted* boundary distances,
    ranked by their expected score (the same for every query, so batched; re-ranking by the
    exact score gains no recall). Code and key are linear in ``g``, so a probe's are the home
    cell's plus the changes of the moved coordinates.

    Returns code (P1, Q, words), key (P1, Q), ok (P1, Q) — probe 0 the home cell —, frac
    (Q, M), and what identifies the probes' moves (template (P, 2M) over sorted sides, side
    order (Q, 2M)) or None.
    """
    g, frac = t.hash.lsh(q)
    lay = t.layout
    key = universal_hash(g, t.hash.coeffs)
    code = lay.encode(g)
    ok = lay.in_range(g)
    m = t.hash.num_pstable
    if num_probes == 0 or m == 0:
        return code[None], key[None], ok[None], frac, None
    nq = q.shape[0]
    tmpl, levels = _levels(m, num_probes, q.device)  # (P, 2M) 0/1
    dist = torch.cat([frac, 1 - frac], 1)  # to the lower (δ = -1) and upper (δ = +1) boundary
    order = torch.argsort(dist, 1)  # order[q, j]: side of the j-th smallest distance
    side_order = order.T  # (2M, Q): sorted positions as rows
    # Side s < M moves coordinate s by -1, side M + s moves it by +1. Where the home cell is in
    # range (else no probe is), a move leaves it exactly from the first or last cell.
    g0 = g[:, :m] - lay.low[:m]
    stays = torch.cat([g0 != 0, g0 != lay.radix[:m] - 1], 1)  # (Q, 2M)
    coeffs, stride = t.hash.coeffs[:m], lay.stride[:m]
    # Key and code are linear in g: a probe's are the home cell's plus the changes of its
    # moved sides, summed level by level in exact int64.
    key = _set_sums(torch.cat([-coeffs, coeffs])[side_order], levels, key, torch.add)
    ok = _set_sums(stays.gather(1, order).T, levels, ok, torch.logical_and)
    if lay.num_words == 1:
        side_code = torch.cat([-stride, stride])[side_order]
        code = _set_sums(side_code, levels, code[:, 0], torch.add)[..., None]
    else:
        p = tmpl.shape[0]
        coord = order % m
        step = torch.where(order < m, -1, 1)
        dcode = tmpl.to(torch.bool) * (step * lay.stride[coord])[:, None, :]  # (Q, P, 2M)
        pcode = code[:, None, :].repeat(1, p, 1)
        pcode.scatter_add_(2, lay.word[coord][:, None, :].expand(nq, p, 2 * m), dcode)
        code = torch.cat([code[None], pcode.transpose(0, 1)])
    return (
        code,
        key,
        ok,
        frac,
        (tmpl, order),
    )


def _probe_frac(
    frac: torch.Tensor,
    moves: tuple[torch.Tensor, torch.Tensor] | None,
    row: torch.Tensor,
    col: torch.Tensor,
) -> torch.Tensor:
    """Fractional position (B, M) of member ``row`` in the cell of its probe ``col`` (0: its
    own cell), for a window centred on it: a coordinate the probe moved sits on the boundary
    it crossed. ``frac`` and ``moves`` as ``probe_codes`` returns them."""
    pfrac = frac[row]
    if moves is None:
        return pfrac
    tmpl, order = moves
    chosen = tmpl[(col - 1).clamp(min=0)].to(torch.bool) & (col > 0)[:, None]
    m = pfrac.shape[1]
    side = torch.zeros_like(chosen).scatter_(1, order[row], chosen)  # by side
    return torch.where(side[:, :m], 1 - 1e-6, torch.where(side[:, m:], 0.0, pfrac))


def tile_probes(
    t: Table,
    q: torch.Tensor,
    rows: torch.Tensor,
    tile: int,
    probes: int,
    *,
    budget: int,
    reach: float | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """The windows each tile scans: its members' probed cells, each cell once.

    Args:
        q: (NT * T, D) the queries in tile order; rows: (NT * T,) their ids, -1 for padding.
        budget: most points of one cell scanned per tile (``LSHIndex.bucket_budget``).
        reach: for prism cells, the distance along the axis from the tile's members within
            which a cell is scanned (None: whole cells).
    Returns:
        start, length: (NT, U) windows (length 0 for repeats and empty cells), and, where
        ``probes`` is 0 (the paper's scheme), the own bucket of every member (NT, T) (-1 if
        its cell holds no indexed point; None otherwise).
    """
    code, key, ok, frac, moves = probe_codes(t, q, probes)  # (P1, R, words), (P1, R)
    ok &= (rows >= 0)[None, :]
    p1, r, words = code.shape
    nt, u = r // tile, tile * p1
    if words == 1 and probes > 0 and t.axis is None and t.layout.span <= _MAP_SPAN * u:
        return _cells_by_map(t, code[..., 0], ok, frac, moves, tile, budget)
    per_tile, width, entry, bucket, home = _cells_by_sort(t, code, key, ok, tile, probes)
    b = bucket.clamp(min=0)
    start = t.start[b]
    count = torch.where(bucket >= 0, t.count[b], 0)
    rel = None
    if t.axis is not None:
        rel = ((q @ t.axis - t.axis_low) / t.step).view(nt, tile)  # in steps along the axis
        if home is None:
            start, count = _prism_windows(t, rel, rows, entry % r, b, bucket, reach)
    if t.max_count > budget and t.hash.num_pstable > 0:
        start = _centre_overfull(t, start, count, entry, b, r, rel, frac, moves, budget)
    # left-aligned: a tile's distinct cells first, so later passes skip the repeats; the
    # entries come tile by tile, so an entry's slot is its place after its tile's first
    et = torch.div(entry % r, tile, rounding_mode="floor")
    rank = torch.arange(entry.numel(), device=entry.device) - (per_tile.cumsum(0) - per_tile)[et]
    out_start, out_len = _pack_windows(nt, width, et, rank, start, count, budget)
    return out_start, out_len, home


def _sizes(per_tile: torch.Tensor) -> tuple[int, int]:
    """The total and (at least 1) the largest of the distinct cells per tile (NT,): the sizes
    of the entry list and of the packed windows, in one host sync."""
    if per_tile.numel() == 0:
        return 0, 1
    total, most = torch.stack([per_tile.sum(), per_tile.max()]).tolist()
    return total, max(1, most)


def _flat_where(mask: torch.Tensor, count: int) -> torch.Tensor:
    """Flat positions (count,) of the true entries of ``mask``, ``count`` read before: a
    fixed-shape compaction, no host sync of its own."""
    return torch.nonzero_static(mask.reshape(-1), size=count).squeeze(1)


def _cells_by_sort(
    t: Table, code: torch.Tensor, key: torch.Tensor, ok: torch.Tensor, tile: int, probes: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """``tile_probes``' distinct cells per tile by a sort of each tile's probes.

    Cells are the same exactly when their codes are: sort each tile's probes by code and look
    up every distinct cell once (members share most of their probes). Multi-word codes are
    grouped by key, then resolved to buckets and deduplicated by bucket.

    Args:
        code: (P1, R, words), key and ok: (P1, R), as ``probe_codes`` returns them (ok also
            false for padding members).
    Returns:
        per_tile: (NT,) each tile's count of distinct cells, and width, the largest (>= 1);
        entry: (E,) the distinct cells' flat (P1, R) probe ids, tile by tile; bucket: (E,)
        their buckets (-1: none); and for the paper's scheme (``probes`` 0) each member's
        own bucket (NT, T), else None.
    """
    p1, r, words = code.shape
    nt, u = r // tile, tile * p1
    by = code[..., 0] if words == 1 else key  # multi-word codes: group by key, then bucket
    # member-major rows (NT, T * P1), one entry of each cell kept: torch.sort is not
    # stable, so among equal codes which member's is the sort's (fixed on a device; the
    # presence map keeps the first member's)
    by = torch.where(ok, by, _NO_KEY).view(p1, nt, tile).permute(1, 2, 0)
    skey, o = torch.sort(by.reshape(nt, u).contiguous(), dim=1)
    first = skey != _NO_KEY
    first[:, 1:] &= skey[:, 1:] != skey[:, :-1]
    # flat (P1, R) id of each sorted slot: probe o % P1 of member o // P1 of its tile
    member = torch.arange(nt, device=code.device)[:, None] * tile + torch.div(
        o, p1, rounding_mode="floor"
    )
    all_entries = (o % p1) * r + member
    per_tile = first.sum(1)
    total, width = _sizes(per_tile)  # the host sync of the sizes
    entry = all_entries.view(-1)[_flat_where(first, total)]  # (E,) flat ids, tile by tile
    group, found = t.cuckoo.lookup(key.view(-1)[entry])
    group = torch.where(found, group, -1)
    need_home = probes == 0  # the paper's scheme scans only each member's own bucket
    if words > 1 or need_home:
        # run of every sorted entry -> its distinct cell (the padding slot E for no cell)
        run = torch.cumsum(first.view(-1), 0) - 1
        run = torch.where(skey.view(-1) == _NO_KEY, entry.numel(), run)
    if words == 1:
        bucket = _walk_chain(t, code.view(-1, words)[entry], group)
        if need_home:
            sorted_bucket = torch.cat([bucket, bucket.new_full((1,), -1)])[run]
    else:  # entries sharing a key may be different cells: resolve them all, dedupe buckets
        grp = torch.cat([group, group.new_full((1,), -1)])[run]
        sorted_bucket = _walk_chain(t, code.view(-1, words)[all_entries.view(-1)], grp)
        srt, o2 = torch.sort(sorted_bucket.view(nt, u), dim=1)
        first = srt >= 0
        first[:, 1:] &= srt[:, 1:] != srt[:, :-1]
        per_tile = first.sum(1)
        total, width = _sizes(per_tile)  # a second host sync, for multi-word codes only
        at = _flat_where(first, total)
        entry = all_entries.gather(1, o2).view(-1)[at]
        bucket = srt.view(-1)[at]
    home = None
    if need_home:  # own bucket of each member (its probe 0)
        home = torch.empty_like(o).view(-1)
        home[all_entries.view(-1)] = sorted_bucket
        home = home.view(p1, r)[0].view(nt, tile)
    return per_tile, width, entry, bucket, home


def _prism_windows(
    t: Table,
    rel: torch.Tensor,
    rows: torch.Tensor,
    member: torch.Tensor,
    b: torch.Tensor,
    bucket: torch.Tensor,
    reach: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Start and count (E,) of the part of each distinct prism cell within ``reach`` of its
    tile's members along the axis; ``rel`` (NT, T): the members' positions in steps,
    ``member`` (E,): the member that probed each cell, ``b``/``bucket``: its bucket.

    A prism cell is unbounded along its axis, but a member's neighbour nearer than the reach
    lies within the reach of the member along it: scan each cell only there, from the lowest
    member minus the reach to the highest plus it (rounded out to whole steps).
    """
    nt, tile = rel.shape
    steps = t.below.shape[1] - 1
    flat = t.below.view(-1)
    row0 = b * (steps + 1)  # each distinct cell's row of step counts
    reach = reach / t.step
    valid = (rows >= 0).view(nt, tile)
    low = torch.where(valid, rel, float("inf")).amin(1) - reach
    high = torch.where(valid, rel, float("-inf")).amax(1) + reach
    low = torch.floor(low).clamp_(0, steps).to(torch.int64)
    high = (torch.floor(high) + 1).clamp_(0, steps).to(torch.int64)
    et = torch.div(member, tile, rounding_mode="floor")  # tile of each distinct cell
    start = t.start[b] + flat[row0 + low[et]]
    count = torch.where(bucket >= 0, flat[row0 + high[et]] - flat[row0 + low[et]], 0)
    return start, count


def _centre_overfull(
    t: Table,
    start: torch.Tensor,
    count: torch.Tensor,
    entry: torch.Tensor,
    b: torch.Tensor,
    r: int,
    rel: torch.Tensor | None,
    frac: torch.Tensor,
    moves: tuple[torch.Tensor, torch.Tensor] | None,
    budget: int,
) -> torch.Tensor:
    """``start`` (E,) with the windows of cells over ``budget`` centred on the member that
    probed them (``entry`` (E,) flat (P1, R) probe ids): along the axis for prism cells
    (``rel`` the members' positions in steps), else on the Morton position of the member in
    the probed cell. Only overfull buckets need the member's position (one host sync)."""
    big = torch.nonzero(count > budget).squeeze(1)
    if big.numel():
        row = entry[big] % r
        if rel is not None:  # centred on the member's position along the axis
            steps = t.below.shape[1] - 1
            flat = t.below.view(-1)
            at = torch.floor(rel.view(-1)[row]).clamp_(0, steps).to(torch.int64)
            centre = t.start[b[big]] + flat[b[big] * (steps + 1) + at] - budget // 2
            lowest = start[big]
            highest = lowest + count[big] - budget
            start[big] = torch.minimum(torch.maximum(centre, lowest), highest)
        else:  # centred on its Morton position in the cell
            col = torch.div(entry[big], r, rounding_mode="floor")
            target = morton_keys(_probe_frac(frac, moves, row, col))
            start[big] = _window_start(t, start[big], count[big], target, budget)
    return start


def _cells_by_map(
    t: Table,
    code: torch.Tensor,
    ok: torch.Tensor,
    frac: torch.Tensor,
    moves: tuple[torch.Tensor, torch.Tensor] | None,
    tile: int,
    budget: int,
) -> tuple[torch.Tensor, torch.Tensor, None]:
    """``tile_probes``' windows by a (tile, code) presence map instead of a sort, where
    one-word codes span few values (``_MAP_SPAN``): one fill and one ``nonzero`` give the
    distinct cells in (tile, code) order, keys are decoded from the codes, and only overfull
    cells look up a member for their window (the first member of the tile, in tile order, to
    probe it). Host syncs: one read of the map's sizes, and two where buckets overflow (as
    many as the sort path's).

    Args:
        code: (P1, R) one-word codes of every member's probes; ok: (P1, R) in range and a
            real member; frac, moves: as ``probe_codes`` returns them.
    """
    lay = t.layout
    dev = code.device
    p1, r = code.shape
    nt = r // tile
    span = lay.span
    tile_of = torch.div(torch.arange(r, device=dev), tile, rounding_mode="floor")
    slot = torch.where(ok, tile_of * span + code, nt * span)  # the last slot: no cell
    present = torch.zeros(nt * span + 1, dtype=torch.bool, device=dev)
    present[slot.view(-1)] = True
    present[-1] = False
    per_tile = present[:-1].view(nt, span).sum(1)
    total, width = _sizes(per_tile)  # the host sync of the sizes
    pos = _flat_where(present, total)  # (E,) distinct (tile, cell), in that order
    et = torch.div(pos, span, rounding_mode="floor")
    cell = pos - et * span
    g = torch.div(cell[:, None], lay.stride, rounding_mode="floor") % lay.radix + lay.low
    group, found = t.cuckoo.lookup(universal_hash(g, t.hash.coeffs))
    bucket = _walk_chain(t, cell[:, None], torch.where(found, group, -1))
    b = bucket.clamp(min=0)
    start = t.start[b]
    count = torch.where(bucket >= 0, t.count[b], 0)
    if t.max_count > budget and t.hash.num_pstable > 0:
        # Only overfull buckets need a member's position: its window is centred on the
        # Morton position of the first member of the tile to probe it.
        big = torch.nonzero(count > budget).squeeze(1)
        if big.numel():
            present.zero_()
            present[pos[big]] = True
            hit = torch.nonzero(present[slot.view(-1)]).squeeze(1)  # entries (P1 * R)
            which = torch.searchsorted(pos[big], slot.view(-1)[hit])
            probe = torch.div(hit, r, rounding_mode="floor")
            member_major = (hit - probe * r) * p1 + probe
            first = torch.full_like(big, r * p1)
            first.scatter_reduce_(0, which, member_major, "amin")
            row = torch.div(first, p1, rounding_mode="floor")
            col = first - row * p1  # the probe (0: the member's own cell)
            target = morton_keys(_probe_frac(frac, moves, row, col))
            start[big] = _window_start(t, start[big], count[big], target, budget)
    rank = torch.arange(et.numel(), device=dev) - (torch.cumsum(per_tile, 0) - per_tile)[et]
    out_start, out_len = _pack_windows(nt, width, et, rank, start, count, budget)
    return out_start, out_len, None


def _pack_windows(
    nt: int,
    width: int,
    tile: torch.Tensor,
    rank: torch.Tensor,
    start: torch.Tensor,
    count: torch.Tensor,
    budget: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each distinct cell's window (start, count clipped to ``budget``) at slot ``rank`` of
    its tile's row: (NT, width) starts and lengths, 0 in the unused slots."""
    out_start = torch.zeros(nt, width, dtype=torch.int64, device=start.device)
    out_len = torch.zeros(nt, width, dtype=torch.int64, device=start.device)
    out_start[tile, rank] = start
    out_len[tile, rank] = count.clamp(max=budget)
    return out_start, out_len


def resolve(t: Table, code: torch.Tensor, key: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    """Bucket id of each cell given by exact ``code`` (..., words) and key (...), or -1.

    The cuckoo table maps the key to its chain of buckets; the bucket whose exact code matches
    is the cell's (key collisions of the universal hash are filtered here).
    """
    group, found = t.cuckoo.lookup(key)
    return _walk_chain(t, code, torch.where(found & ok, group, -1))


def _walk_chain(t: Table, code: torch.Tensor, group: torch.Tensor) -> torch.Tensor:
    """The bucket of key group ``group`` (..., -1: none) whose exact code is ``code``, or -1."""
    found = group >= 0
    group = group.clamp(min=0)
    first = t.group_start[group]
    size = t.group_size[group]
    bucket = torch.full_like(group, -1)
    last = t.chain.numel() - 1
    for j in range(t.max_group):  # chains longer than 1 only on universal-hash collisions
        b = t.chain[(first + j).clamp(max=last)]
        match = found & (size > j) & (t.code[b] == code).all(-1)
        bucket = torch.where(match, b, bucket)
    return bucket


def _window_start(
    t: Table, start: torch.Tensor, count: torch.Tensor, target: torch.Tensor | None, budget: int
) -> torch.Tensor:
    """First position of the ``budget``-long window of each bucket centred on ``target``."""
    if target is None:
        return start
    lo, hi = start.clone(), start + count
    last = t.sec.numel() - 1
    for _ in range(max(1, math.ceil(math.log2(t.max_count + 1)))):
        active = lo < hi
        mid = torch.div(lo + hi, 2, rounding_mode="floor")
        right = t.sec[mid.clamp(max=last)] < target
        lo = torch.where(active & right, mid + 1, lo)
        hi = torch.where(active & ~right, mid, hi)
    rank = lo - start
    offset = (rank - budget // 2).clamp(min=0)
    offset = torch.minimum(offset, (count - budget).clamp(min=0))
    return start + offset


def table_order(t: Table, qx: torch.Tensor) -> torch.Tensor:
    """Queries sorted like the table's points (tile order): by own bucket (absent cells
    first), then Morton; for prism cells in Hilbert order of (cell, segment along the axis),
    then along it."""
    if t.tile_order is not None:
        g, _ = t.hash.lsh(qx)
        along = qx @ t.axis
        seg = torch.floor((along - t.axis_low) / t.segment)
        seg = seg.clamp_(0, t.num_segments - 1).to(torch.int64)
        key = prism_tile_key(g, seg, t.layout, t.hash.num_pstable, t.num_segments)
        order = torch.sort(along).indices  # within a (cell, segment) pair along the axis
        return order[torch.sort(key[order], stable=True).indices]
    code, key, ok, frac, _ = probe_codes(t, qx, 0)
    bucket = resolve(t, code, key, ok)[0]
    order = torch.sort(morton_keys(frac), stable=True).indices
    return order[torch.sort(bucket[order], stable=True).indices]
