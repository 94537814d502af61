"""One LSH hash table: points sorted into buckets, and key -> bucket chain in a cuckoo table.

Build (the paper's Algorithm 1): hash every point to ``g`` (p-stable + sign hashes), reduce ``g``
to a key with the universal hash, ``torch.sort`` the points by (exact code of ``g``, position
key), find the buckets (runs of equal code) by a difference and a prefix sum, reorder the
buckets along a Hilbert curve over their cells, and store key -> bucket chain in a
:class:`CuckooTable` (a chain is longer than one bucket only on key collisions). With one
p-stable hash fewer than Euclidean columns the cells are prisms, unbounded along one axis: their
points are then sorted along it, with step counts that give a cell's part within reach of a tile
in two lookups, and tiles follow a Hilbert order of (cell, segment along the axis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from torchplan.errors import InputError
from torchplan.knn.cuckoo import CuckooTable
from torchplan.knn.hashing import CodeLayout, TableHash, cell_hilbert, morton_keys, universal_hash

__all__ = ["BuildStats", "Table", "build_table", "expand_windows", "prism_axis", "prism_tile_key"]

# Tiles of prism cells cut the axis into segments of this many bucket widths: a tile then
# spans little of the axis, so the parts of its cells within its reach stay short.
_SEGMENT = 0.3
_RANGE_SAMPLE = 65536  # points of the cells' range estimate (``TableHash.with_range``)
_MAX_CELL = float(2**40)  # largest cell index: the universal hash is exact below it


def _robust_range(
    along: torch.Tensor, sample: torch.Tensor, bucket_width: float
) -> tuple[float, float]:
    """The range of positions ``along`` the prism axis that its steps cover: the points'
    range, cut to the sample's 0.1% and 99.9% quantiles widened by half their distance and two
    bucket widths (outliers then fall in the first or last step rather than stretching all)."""
    lo, hi = (float(v) for v in torch.aminmax(along))
    qs = torch.tensor([1e-3, 1 - 1e-3], dtype=sample.dtype, device=sample.device)
    q_lo, q_hi = (float(v) for v in torch.quantile(sample, qs))
    pad = 0.5 * (q_hi - q_lo) + 2 * bucket_width
    return max(lo, q_lo - pad), min(hi, q_hi + pad)


@dataclass
class Table:
    """One hash table: sorted points, buckets, key -> bucket-chain cuckoo table."""

    hash: TableHash
    layout: CodeLayout
    perm: torch.Tensor  # (N,) point id at each sorted position
    sec: torch.Tensor  # (N,) Morton key (prisms: position along the axis) at each sorted
    # position, non-decreasing in a bucket
    bpos: torch.Tensor  # (N,) bucket id of each sorted position
    start: torch.Tensor  # (B,) first sorted position of each bucket
    count: torch.Tensor  # (B,) points in each bucket
    code: torch.Tensor  # (B, words) exact code of each bucket's g
    chain: torch.Tensor  # (B,) bucket ids ordered by key
    group_start: torch.Tensor  # (K,) first chain position of each unique key
    group_size: torch.Tensor  # (K,) buckets sharing each unique key
    cuckoo: CuckooTable  # unique key -> group index
    max_group: int
    max_count: int
    # Prism cells (one fewer p-stable hash than Euclidean columns) are unbounded along one
    # unit direction, ``axis`` (D,). Each bucket's points are then sorted along it, and
    # ``below`` (B, S + 1) counts those of each bucket below each of S steps of length
    # ``step`` along it (from ``axis_low``), so that a bucket's part within reach of a tile is
    # two lookups; tiles are runs of ``tile_order`` (N,), the points in Hilbert order of
    # (cell, segment of ``segment`` along the axis).
    axis: torch.Tensor | None = None
    below: torch.Tensor | None = None
    tile_order: torch.Tensor | None = None
    axis_low: float = 0.0
    step: float = 1.0
    segment: float = 1.0
    num_segments: int = 1
    # Density classes (``_density``): the class of the queries this table serves (None: all)
    # and its width over the index's base width.
    route: int | None = None
    width_scale: float = 1.0

    def to(self, device: torch.device | str) -> Table:
        moved = {
            name: getattr(self, name).to(device)
            for name in (
                "hash", "layout", "perm", "sec", "bpos", "start", "count", "code", "chain",
                "group_start", "group_size", "cuckoo",
            )
        }  # fmt: skip
        prism = {
            name: None if getattr(self, name) is None else getattr(self, name).to(device)
            for name in ("axis", "below", "tile_order")
        }
        return Table(
            **moved, **prism, max_group=self.max_group, max_count=self.max_count,
            axis_low=self.axis_low, step=self.step, segment=self.segment,
            num_segments=self.num_segments, route=self.route, width_scale=self.width_scale,
        )  # fmt: skip


@dataclass
class BuildStats:
    """Build statistics (host numbers, one entry per table), for benchmarks and debugging."""

    buckets: list[int] = field(default_factory=list)
    max_bucket: list[int] = field(default_factory=list)
    key_collisions: list[int] = field(default_factory=list)
    cuckoo_rounds: list[int] = field(default_factory=list)

    def add(self, t: Table) -> None:
        """Record the statistics of table ``t``."""
        self.buckets.append(int(t.start.numel()))
        self.max_bucket.append(t.max_count)
        self.key_collisions.append(int(t.start.numel() - t.group_start.numel()))
        self.cuckoo_rounds.append(t.cuckoo.rounds)


def build_table(
    x: torch.Tensor,
    gen: torch.Generator,
    *,
    num_hashes: int,
    bucket_width: float,
    spherical: tuple[tuple[int, int], ...],
    sign_hashes: int,
    orthogonal: bool,
    prisms: bool,
    cuckoo_subtables: int,
    cuckoo_load: float,
    cuckoo_seed: int,
    width_name: str = "LSHConfig(bucket_width)",
) -> Table:
    """One table over the (shifted, weighted) points ``x`` (N, D), its hashes drawn from
    ``gen``; ``prisms``: sort prism cells along their axis (see :class:`Table`). Raises
    InputError naming ``width_name`` where the bucket width is too small for the points."""
    th = TableHash.draw(
        x.shape[1],
        num_hashes,
        bucket_width,
        None,  # the metric weights are already applied to x
        spherical,
        sign_hashes,
        gen,
        x.dtype,
        orthogonal=orthogonal,
    ).to(x.device)
    # the cells' range from a sample of the points (strided: no draw from ``gen``)
    sample = x[:: max(1, -(-x.shape[0] // _RANGE_SAMPLE))]
    th = th.with_range(th.project(sample))
    if th.low is not None:
        cells = float(torch.maximum(th.high.abs(), th.low.abs()).max())  # one host sync
        if cells > _MAX_CELL:
            raise InputError(
                f"{width_name}: bucket width {bucket_width:.3g} (in units of the points' "
                f"spread) makes cells up to {cells:.3g} from the origin along a hash; at most "
                f"{_MAX_CELL:.3g} (2**40) keep the hash keys exact: use a wider bucket_width"
            )
    g, frac = th.lsh(x)
    layout = CodeLayout.fit(g)
    code = layout.encode(g)
    key = universal_hash(g, th.coeffs)
    axis = prism_axis(th, spherical) if prisms else None
    axis = None if axis is None else axis.to(x.device, x.dtype)
    along = None if axis is None else x @ axis  # (N,)
    if along is not None:
        low, high = _robust_range(along, sample @ axis, bucket_width)  # a few host syncs
        if high - low <= 2 * bucket_width:  # cells no longer along the axis than across
            along = None
    sec = morton_keys(frac) if along is None else along
    m = th.num_pstable
    perm, start, count, new, code_sorted = _sort_buckets(code, sec, g, layout, m)
    bpos = torch.cumsum(new, 0) - 1
    bucket_code = code_sorted[start]
    bucket_key = key[perm[start]]
    chain, group_start, group_size, cuckoo = _key_groups(
        bucket_key, num_subtables=cuckoo_subtables, load_factor=cuckoo_load, seed=cuckoo_seed
    )
    max_group = int(group_size.max())
    max_count = int(count.max())
    sec = sec[perm]
    prism = {}
    if along is not None:
        prism = _prism_cells(g, perm, sec, new, start, bpos, layout, m, low, high, bucket_width)
        prism["axis"] = axis
    return Table(
        th, layout, perm, sec, bpos, start, count, bucket_code, chain, group_start,
        group_size, cuckoo, max_group, max_count, **prism,
    )  # fmt: skip


def _sort_buckets(
    code: torch.Tensor, sec: torch.Tensor, g: torch.Tensor, layout: CodeLayout, m: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The points sorted into buckets: by (code words, position key ``sec``), then the buckets
    in Hilbert order of their ``m`` p-stable cells. Returns perm (N,), start and count (B,),
    the first-of-bucket flags (N,) and the codes (N, words) in that order."""
    n = code.shape[0]
    # Sort by (code words, position key): stable sorts from the least significant key up.
    perm = torch.sort(sec, stable=True).indices
    for w in range(code.shape[1] - 1, -1, -1):
        perm = perm[torch.sort(code[perm, w], stable=True).indices]
    code_sorted = code[perm]
    new = torch.ones(n, dtype=torch.bool, device=code.device)
    if n > 1:
        new[1:] = (code_sorted[1:] != code_sorted[:-1]).any(1)
    start = torch.nonzero(new).squeeze(1)  # one host sync: the number of buckets
    count = torch.diff(start, append=start.new_tensor([n]))
    # buckets in Hilbert order of their p-stable cells (cell_hilbert), keyed once per bucket
    # (a bucket's points share their cell), ties in code order
    hk = cell_hilbert(g[perm[start], :m] - layout.low[:m], layout.radix[:m])
    if hk is not None:
        by = torch.sort(hk, stable=True).indices
        start, count = start[by], count[by]
        perm = perm[expand_windows(start[None], count[None], n, n).view(-1)]
        start = torch.cumsum(count, 0) - count
        code_sorted = code[perm]
        new = torch.zeros(n, dtype=torch.bool, device=code.device)
        new[start] = True
    return perm, start, count, new, code_sorted


def _key_groups(
    bucket_key: torch.Tensor, *, num_subtables: int, load_factor: float, seed: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, CuckooTable]:
    """Buckets grouped by key, a chain per unique key (longer than one bucket only on hash
    collisions): chain (B,), group_start and group_size (K,), and the cuckoo table of unique
    key -> group."""
    key_sorted, chain = torch.sort(bucket_key, stable=True)
    knew = torch.ones_like(key_sorted, dtype=torch.bool)
    knew[1:] = key_sorted[1:] != key_sorted[:-1]
    group_start = torch.nonzero(knew).squeeze(1)
    group_size = torch.diff(group_start, append=group_start.new_tensor([chain.numel()]))
    unique_keys = key_sorted[group_start]
    cuckoo = CuckooTable.build(
        unique_keys,
        num_subtables=num_subtables,
        load_factor=load_factor,
        seed=seed,
        check_unique=False,
    )
    return chain, group_start, group_size, cuckoo


def _prism_cells(
    g: torch.Tensor,
    perm: torch.Tensor,
    sec: torch.Tensor,
    new: torch.Tensor,
    start: torch.Tensor,
    bpos: torch.Tensor,
    layout: CodeLayout,
    m: int,
    low: float,
    high: float,
    bucket_width: float,
) -> dict:
    """The prism fields of :class:`Table` but ``axis``: step counts of every bucket along the
    axis (positions ``sec`` (N,) in sorted order, from ``low`` to ``high``) and the tile order."""
    n, nb = sec.numel(), start.numel()
    # steps of a tenth of W along the axis, fewer where the table would outgrow 4 N
    steps = max(1, min(math.ceil((high - low) / (0.1 * bucket_width)), 4 * n // nb))
    step = (high - low) / steps
    at = torch.floor((sec - low) / step).clamp_(0, steps - 1).to(torch.int64)
    below = torch.zeros(nb * (steps + 1), dtype=torch.int64, device=sec.device)
    below.index_add_(0, bpos * (steps + 1) + at + 1, torch.ones_like(at))
    below = below.view(nb, steps + 1).cumsum_(1)
    segment = _SEGMENT * bucket_width
    segs = max(1, min(1 << 16, math.ceil((high - low) / segment)))
    prism = dict(below=below, axis_low=low, step=step, segment=segment, num_segments=segs)
    # (cell, segment) pairs are runs of the sorted points: key each run once
    seg = torch.floor((sec - low) / segment).clamp_(0, segs - 1).to(torch.int64)
    pnew = new.clone()
    pnew[1:] |= seg[1:] != seg[:-1]
    pstart = torch.nonzero(pnew).squeeze(1)
    pcount = torch.diff(pstart, append=pstart.new_tensor([n]))
    tk = prism_tile_key(g[perm[pstart]], seg[pstart], layout, m, segs)
    if tk is not None:
        by = torch.sort(tk, stable=True).indices
        at = expand_windows(pstart[by][None], pcount[by][None], n, n).view(-1)
        prism["tile_order"] = perm[at]
    return prism


def prism_axis(th: TableHash, spherical: tuple[tuple[int, int], ...]) -> torch.Tensor | None:
    """Unit direction (D,) float64 orthogonal to every p-stable direction, in the Euclidean
    columns, where they leave exactly one such direction (cells are prisms); else None."""
    a = th.proj.double().cpu()
    d = a.shape[1]
    euclid = torch.ones(d, dtype=torch.bool)
    for lo, hi in spherical:
        euclid[lo:hi] = False
    m = th.num_pstable
    if m == 0 or int(euclid.sum()) != m + 1:
        return None
    q = torch.linalg.qr(a[:, euclid].T, mode="complete")[0]  # (M + 1, M + 1)
    axis = torch.zeros(d, dtype=torch.float64)
    axis[euclid] = q[:, m]
    return axis


def prism_tile_key(
    g: torch.Tensor, seg: torch.Tensor, layout: CodeLayout, m: int, num_segments: int
) -> torch.Tensor | None:
    """Hilbert keys (P,) of (p-stable cell, segment along the prism axis) pairs, the cells
    clamped into the indexed range: the tile order."""
    cells = torch.minimum((g[:, :m] - layout.low[:m]).clamp(min=0), layout.radix[:m] - 1)
    radix = torch.cat([layout.radix[:m], layout.radix.new_tensor([num_segments])])
    return cell_hilbert(torch.cat([cells, seg[:, None]], 1), radix)


def expand_windows(
    start: torch.Tensor, length: torch.Tensor, width: int, pad_pos: int
) -> torch.Tensor:
    """Positions of each row's windows laid end to end: (NT, U) windows -> (NT, width), the
    rest of a row filled with ``pad_pos``."""
    nt = length.shape[0]
    # a last window per row pads it to ``width``: the slots then come out in row-major order,
    # and slot s of a window starting at position p and at slot b is position p - b + s
    pad = width - length.sum(1, keepdim=True)
    lens = torch.cat([length, pad], 1).reshape(-1)
    starts = torch.cat([start, start.new_full(pad.shape, pad_pos)], 1).reshape(-1)
    shift = starts - (torch.cumsum(lens, 0) - lens)
    pos = torch.repeat_interleave(shift, lens, output_size=nt * width)
    pos += torch.arange(nt * width, device=pos.device)
    return pos.clamp_(max=pad_pos).view(nt, width)
