"""k-nearest neighbours by locality-sensitive hashing, after Pan, Lauterbach & Manocha (ICRA 2010).

Build, per table (Algorithm 1): hash every point to ``g`` (p-stable + sign hashes), reduce ``g`` to
a key with the universal hash, ``torch.sort`` the points by (Hilbert key of the cell, exact code
of ``g``, Morton key of the point's position inside its cell), find the buckets (runs of equal
code) by a difference and a prefix sum, and store key -> bucket in a :class:`CuckooTable`.

Query, per table: hash the query, look its key up (at most f probes), walk the (rarely longer
than one) chain of buckets sharing that key to the one whose exact code matches, and scan a
window of at most ``bucket_budget`` points of it centred on the query's Morton position — so an
overfull bucket costs a bounded amount and its scanned part is the part nearest the query.
With one hash fewer than dimensions (7-D) the cells are prisms, unbounded along one axis: their
points are sorted along it instead, and a tile scans only the part within reach of its members.
Multi-probe LSH (Lv et al., VLDB 2007) adds the ``num_probes`` neighbouring buckets most likely
to hold near points, ranked per query by the distance of its projections to the cell boundaries.
Candidates of one table are distinct points; the per-table top k are merged across tables with
duplicates removed. Wide tiles (high dimensions) are ranked in bfloat16 on CPUs with bfloat16
dot products and their best columns measured exactly; all-kNN lists then take in the points
that list them (reverse neighbours).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import lru_cache

import torch

from torchplan.errors import InputError, check_positive_int
from torchplan.knn.brute import (
    KNNResult,
    check_points,
    check_queries,
    check_weights,
    empty_result,
    exact_distances,
)
from torchplan.knn.cuckoo import CuckooTable
from torchplan.knn.hashing import CodeLayout, TableHash, cell_hilbert, morton_keys, universal_hash

__all__ = ["LSHConfig", "LSHIndex"]

_NO_KEY = torch.iinfo(torch.int64).max  # marks probes of cells outside the indexed range
_PROBE_STEPS = (32, 40, 48, 64)  # probe counts LSHConfig(num_probes=None) tries, fewest first
_BLOCK_BYTES = 24 << 20  # one batch of tiles' distances (measured best between 8 and 64 MB)
# A tile whose distance block exceeds _SLICE_ABOVE (14-D: 384 x 22,000 columns; 7-D tiles stay
# under it) is computed in row slices of _SLICE_BYTES, each reduced while in cache.
_SLICE_ABOVE = 8 << 20
_SLICE_BYTES = 4 << 20
_GROUP = 8  # smallest_k's column groups
# Tiles find their distinct probed cells by a presence map over (tile, code) where one-word
# codes span at most _MAP_SPAN times the probes of a tile, else by a sort of those probes.
_MAP_SPAN = 4
# Wide tiles ranked in bfloat16 (LSHConfig.bf16_scan) narrow to _BF16_MARGIN column groups and
# then columns beyond k for the exact measure: rounding reorders near ties. 50k uniform 14-D
# points, two seeds, without reverse neighbours: recall 0.9616 and 0.9575 as in float32 with 4
# (or 8) more groups and columns; 0.9558 and 0.9520 with no more groups, 0.9554 and 0.9516
# with no more columns.
_BF16_MARGIN = 4


@dataclass(frozen=True)
class LSHConfig:
    """Parameters of an :class:`LSHIndex`. The defaults aim at recall@15 >= 0.95 on planning data.

    Attributes:
        num_tables: L, the number of hash tables (>= 1). None starts from 1 (2 where the cells
            have fewer neighbours, 3**M - 1, than the probe count: low dimensions) and adds
            tables, up to ``max_tables``, until the recall@``k_hint`` estimated at build time
            reaches ``target_recall``: high-dimensional data needs more tables than low.
        target_recall: the recall@``k_hint`` that ``num_tables=None`` builds for, estimated on
            about ``recall_sample`` indexed points (runs of neighbours in the first table's
            order, searched as all-kNN tiles are) against brute force, ties counted as found.
        max_tables: most tables ``num_tables=None`` builds (>= 1).
        recall_sample: points of the recall estimate (>= 1; at least two runs of
            ``tile_size``, fewer when N is smaller).
        num_hashes: M, p-stable hashes per table; None picks ``default_num_hashes`` of the
            data's intrinsic dimension (estimated at build time).
        bucket_width: W in weighted units; None sets ``width_factor`` times the median distance to
            the ``k_hint``-th neighbour, estimated from a sample at build time.
        width_factor: W / (k-th neighbour distance) when ``bucket_width`` is None; None:
            ``default_width_factor`` of the intrinsic dimension and M.
        num_probes: extra buckets probed per table (multi-probe LSH); 0 is the paper's scheme.
            None: 64 where ``num_tables`` is given; with ``num_tables=None`` the first of 32,
            40, 48 and 64 whose estimated recall reaches ``target_recall``, before any table is
            added (uniform points, 7-D from 100k to 1M and 50k in 14-D: 32).
        query_probes: probes for ``query()`` (points that are not indexed, which share fewer
            probes with their tile mates); None is twice ``num_probes``. A search without
            probes scans each query's own bucket only, as in the paper.
        bucket_budget: C, at most this many points scanned in each probed bucket per query.
            None: 128, or 256 from intrinsic dimension 7 up (see ``tile_size``).
        tile_size: queries that share one scan: a tile of this many queries, consecutive in a
            table's order, scans the union of their probed windows (1: each query alone).
            None: 96, or 384 from intrinsic dimension 7 up (uniform 8-D points), where
            neighbours spread over many cells (uniform 14-D points: one table then reaches
            recall 0.95, where tiles of 96 needed three).
        slab_margin: with one p-stable hash fewer than Euclidean columns (the default in 7-D and
            8-D) a cell is a prism, unbounded along one axis; a tile then scans only the
            part of each probed cell within this many k-th-neighbour distances (the build's
            estimate, see ``bucket_width``) of its members along that axis. Uniform 7-D
            points, 32 probes: 28% fewer candidates per tile at 1M points (recall 0.966
            against 0.961) and 15% at 100k (0.964 against 0.968); 0.5 lost more recall
            (0.958 at 100k). None scans whole cells.
        spherical: column ranges ``(lo, hi)`` of the points that hold unit vectors (spherical
            joints); they are hashed by sign random projections (Sec. IV-D), not p-stable ones.
        sign_hashes: sign projections per spherical range.
        orthogonal: a table's p-stable directions mutually orthogonal, each of the Gaussian's
            mean squared length (fewer bad tables: see ``hashing.orthogonal_directions``); False
            draws them Gaussian, as the paper does and ``paper()`` does. Orthogonal cells are
            smaller at equal W, so with a fixed L and no probes they find less: 50k 6-D points,
            160 tables, 97.6% of points with >= 14 of 15 neighbours against 99% at 80 Gaussian.
        bf16_scan: rank the columns of wide tiles (the union scans of high-dimensional data)
            by squared distances computed in bfloat16, then measure ``_BF16_MARGIN`` columns
            more than needed exactly (so the recall estimate's brute force too). None: where
            the points are on a CPU with bfloat16 dot products (AVX512-BF16 or AMX:
            ``bf16_native``), whose bfloat16 products run several times
            faster than float32 ones, and where bfloat16's rounding of |x|^2 is under 2% of the
            squared k-th-neighbour distance. True: also elsewhere (GPUs included), except
            where tiles must be centred for float precision (``_centre_tiles``); False: never.
        reverse_neighbours: ``all_knn`` also offers every point to the points it found, as a
            candidate at the distance already measured (the relation is nearly symmetric:
            where j is among i's nearest, i is likely among j's). Uniform 14-D points, 50k, one
            table: recall 0.973 -> 0.988 with 32 probes, 0.936 -> 0.967 with 16. Not in
            ``paper()``; the build's recall estimate leaves it out, so it only adds.
        k_hint: the k that sizes the default bucket width.
        seed: seed of every random choice (same seed, same device: same index and results).
        memory_budget: bytes for one chunk of per-query candidate work.
        cuckoo_load: load factor of the cuckoo tables.
        cuckoo_subtables: sub-tables of each cuckoo table (>= 3).
    """

    num_tables: int | None = None
    target_recall: float = 0.95
    max_tables: int = 8
    recall_sample: int = 768
    num_hashes: int | None = None
    bucket_width: float | None = None
    width_factor: float | None = None
    num_probes: int | None = None
    query_probes: int | None = None
    bucket_budget: int | None = None
    tile_size: int | None = None
    slab_margin: float | None = 0.7
    spherical: tuple[tuple[int, int], ...] = ()
    sign_hashes: int = 4
    orthogonal: bool = True
    bf16_scan: bool | None = None
    reverse_neighbours: bool = True
    k_hint: int = 15
    seed: int = 0
    memory_budget: int = 1 << 28
    cuckoo_load: float = 0.7
    cuckoo_subtables: int = 3

    @classmethod
    def paper(
        cls, num_tables: int, num_hashes: int, bucket_width: float | None = None, **kw
    ) -> LSHConfig:
        """The paper's scheme: L tables, M Gaussian hashes, one bucket per table (no probes)."""
        kw.setdefault("orthogonal", False)
        kw.setdefault("reverse_neighbours", False)
        return cls(
            num_tables=num_tables,
            num_hashes=num_hashes,
            bucket_width=bucket_width,
            num_probes=0,
            **kw,
        )

    @classmethod
    def auto(
        cls,
        points: torch.Tensor,
        k: int = 15,
        target_recall: float = 0.95,
        *,
        weights: torch.Tensor | None = None,
        time_budget: float = 60.0,
        seed: int = 0,
    ) -> LSHConfig:
        """Choose M, W, L, probes and tile size for ``target_recall`` from a sample of the data.

        See :func:`torchplan.knn.autotune.auto_config`.
        """
        from torchplan.knn.autotune import auto_config

        return auto_config(
            points, k, target_recall, weights=weights, time_budget=time_budget, seed=seed
        )

    def validate(self, dim: int) -> None:
        """Raise InputError for out-of-range fields (``dim`` is the point dimension)."""
        if self.num_tables is not None:
            check_positive_int(self.num_tables, "LSHConfig(num_tables)")
        if self.num_hashes is not None:
            check_positive_int(self.num_hashes, "LSHConfig(num_hashes)")
        if not (isinstance(self.target_recall, (int, float)) and 0 < self.target_recall <= 1):
            raise InputError(
                f"LSHConfig(target_recall): expected a number in (0, 1], got {self.target_recall!r}"
            )
        check_positive_int(self.max_tables, "LSHConfig(max_tables)")
        check_positive_int(self.recall_sample, "LSHConfig(recall_sample)")
        if self.bucket_width is not None and not (
            math.isfinite(self.bucket_width) and self.bucket_width > 0
        ):
            raise InputError(f"LSHConfig(bucket_width): expected > 0, got {self.bucket_width}")
        if self.width_factor is not None and not (
            math.isfinite(self.width_factor) and self.width_factor > 0
        ):
            raise InputError(f"LSHConfig(width_factor): expected > 0, got {self.width_factor}")
        for name in ("num_probes", "query_probes"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InputError(f"LSHConfig({name}): expected an int >= 0, got {value!r}")
        for name in ("bucket_budget", "tile_size"):
            if getattr(self, name) is not None:
                check_positive_int(getattr(self, name), f"LSHConfig({name})")
        check_positive_int(self.sign_hashes, "LSHConfig(sign_hashes)")
        if self.bf16_scan is not None and not isinstance(self.bf16_scan, bool):
            raise InputError(
                f"LSHConfig(bf16_scan): expected None or a bool, got {self.bf16_scan!r}"
            )
        if not isinstance(self.reverse_neighbours, bool):
            raise InputError(
                f"LSHConfig(reverse_neighbours): expected a bool, got {self.reverse_neighbours!r}"
            )
        if not isinstance(self.orthogonal, bool):
            raise InputError(f"LSHConfig(orthogonal): expected a bool, got {self.orthogonal!r}")
        check_positive_int(self.k_hint, "LSHConfig(k_hint)")
        check_positive_int(self.memory_budget, "LSHConfig(memory_budget)")
        if self.slab_margin is not None and not (
            isinstance(self.slab_margin, (int, float))
            and math.isfinite(self.slab_margin)
            and self.slab_margin >= 0
        ):
            raise InputError(
                f"LSHConfig(slab_margin): expected None or a number >= 0, got {self.slab_margin!r}"
            )
        covered = set()
        for rng in self.spherical:
            if len(rng) != 2 or not (0 <= rng[0] < rng[1] <= dim):
                raise InputError(
                    f"LSHConfig(spherical): expected column ranges (lo, hi) with "
                    f"0 <= lo < hi <= {dim}, got {rng}"
                )
            span = set(range(rng[0], rng[1]))
            if span & covered:
                raise InputError(f"LSHConfig(spherical): ranges overlap: {self.spherical}")
            covered |= span


def default_num_hashes(dim: int) -> int:
    """M for data of (intrinsic) dimension D: D up to 6, 6 at 7, then 5.

    Measured on uniform data with the default width and probes: fewer hashes than dimensions
    leave cells unbounded along some direction (slabs), more make cells too small to hold the
    neighbours; D - 1 was best at D = 7 (recall and time). Above, with the tiles and windows of
    ``default_tiling``, larger cells in fewer directions won (50k uniform points, W from
    ``default_width_factor``, one table and 32 probes each, one process): at 14-D, 5 hashes
    0.80-0.87 s (recall 0.977-0.978) against 7 hashes 0.93-0.97 s (0.979-0.981); at 12-D
    0.60 against 0.80 s, at 10-D 0.88 against 0.95 s (7 hashes needed 40 and 48 probes there),
    recall 0.986-0.987 against 0.983-0.984. 4 hashes needed two tables at 14-D.
    """
    return max(1, dim if dim <= 6 else (6 if dim == 7 else 5))


def default_width_factor(intrinsic_dim: float, num_hashes: int | None = None) -> float:
    """W / (k-th neighbour distance): 2.5; 2.2 from intrinsic dimension 7 up (with the wide
    tiles of ``default_tiling``); 1.7 where it rounds to 8 or more and ``num_hashes`` is the
    five of ``default_num_hashes`` there (None: taken to be so), cells unbounded in more
    directions being made narrower. Uniform points, 50k, 32 probes, ``reverse_neighbours``:
    at 8-D (intrinsic about 7.3, six hashes) recall 0.992-0.997, and with seven hashes at
    12-D 0.978-0.991 for 2.2-2.5, with 21% fewer columns scanned at 14-D for 2.2; in 7-D
    (intrinsic 6.5) 2.2 lost recall (100k points: 0.937 against 0.968 without reverse
    neighbours). With five hashes at 14-D (two seeds), 1.7 gave estimates of 0.959-0.966, 1.6
    came within 0.005 of the recall gate (0.955-0.959) and 1.5 needed 48 probes."""
    if round(intrinsic_dim) >= 8 and num_hashes in (None, 5):
        return 1.7
    return 2.2 if intrinsic_dim >= 7.0 else 2.5


def default_tiling(intrinsic_dim: float) -> tuple[int, int]:
    """(tile size, bucket budget) for data of this intrinsic dimension: (96, 128), or
    (384, 256) from 7 up (uniform 8-D points and above), where a query's neighbours lie in
    many cells and the wider union of a large tile is what finds them."""
    return (384, 256) if intrinsic_dim >= 7.0 else (96, 128)


@dataclass
class _Table:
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

    def to(self, device: torch.device | str) -> _Table:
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
        return _Table(
            **moved, **prism, max_group=self.max_group, max_count=self.max_count,
            axis_low=self.axis_low, step=self.step, segment=self.segment,
            num_segments=self.num_segments,
        )  # fmt: skip


@dataclass
class _Stats:
    """Build statistics (host numbers), for benchmarks and debugging."""

    buckets: list[int] = field(default_factory=list)
    max_bucket: list[int] = field(default_factory=list)
    key_collisions: list[int] = field(default_factory=list)
    cuckoo_rounds: list[int] = field(default_factory=list)


class LSHIndex:
    """Approximate k-nearest-neighbour index over fixed points, on the points' device.

    Args:
        points: (N, D) floating points (N >= 1), finite.
        config: an :class:`LSHConfig` (defaults when None).
        weights: (D,) positive metric weights λ; distances are ``||λ ⊙ (x - y)||``.

    ``query(queries, k)`` and ``all_knn(k)`` return a :class:`KNNResult` whose ``idx`` index rows
    of ``points``; rows are padded with idx -1 / dist inf where fewer than k candidates were found.
    """

    def __init__(
        self,
        points: torch.Tensor,
        config: LSHConfig | None = None,
        *,
        weights: torch.Tensor | None = None,
    ):
        points = check_points(points, "LSHIndex(points)")
        config = config or LSHConfig()
        if not isinstance(config, LSHConfig):
            raise InputError(f"LSHIndex(config): expected an LSHConfig, got {type(config)}")
        config.validate(points.shape[1])
        self.config = config
        self.weights = check_weights(weights, "LSHIndex(weights)", points)
        self.points = points
        x = points if self.weights is None else points * self.weights
        # Shift the Euclidean columns to their mean: distances in matrix-product form then
        # lose little precision (the sign-hashed unit vectors stay as they are).
        euclid = torch.ones(points.shape[1], dtype=torch.bool, device=points.device)
        for lo, hi in config.spherical:
            euclid[lo:hi] = False
        self._shift = torch.where(euclid, x.mean(0), 0.0)
        self._x = x - self._shift
        knn_distance, self.intrinsic_dim = estimate_scale(self._x, config.k_hint, seed=config.seed)
        euclid_dims = int(euclid.sum())
        self.num_hashes = config.num_hashes or default_num_hashes(
            max(1, min(euclid_dims, round(self.intrinsic_dim)))
        )
        factor = config.width_factor or default_width_factor(self.intrinsic_dim, self.num_hashes)
        self.bucket_width = config.bucket_width or factor * knn_distance
        tile, budget = default_tiling(self.intrinsic_dim)
        self.tile_size = config.tile_size or tile
        self.bucket_budget = config.bucket_budget or budget
        # Centre every tile too when float rounding of |x|^2 could rival neighbour distances.
        extent = float(self._x.abs().amax()) if self._x.numel() else 0.0
        eps = torch.finfo(points.dtype).eps
        self._centre_tiles = eps * (2 * extent) ** 2 > 1e-4 * max(knn_distance, 1e-30) ** 2
        self._reach = None if config.slab_margin is None else config.slab_margin * knn_distance
        # bfloat16 keeps about 3 significant digits of |x|^2: rank in it where the squared
        # norms it loses (a 2^-8 part of their mean) are small beside neighbour distances
        mean_sq = float(self._x.square().sum(1).mean()) if len(self) else 0.0
        self._bf16_precise = 2.0**-8 * mean_sq <= 0.02 * knn_distance**2
        self._bf16 = self._bf16_wanted(points.device)
        self.stats = _Stats()
        gen = torch.Generator().manual_seed(config.seed)
        num_tables = config.num_tables
        self.estimated_recall: float | None = None
        self._recall_sample: tuple[torch.Tensor, torch.Tensor] | None = None
        adaptive = config.num_probes is None and num_tables is None and len(self) > 1
        self.num_probes = _PROBE_STEPS[-1] if config.num_probes is None else config.num_probes
        if num_tables is None:
            neighbours = 3 ** min(self.num_hashes, 20) - 1
            num_tables = min(2 if neighbours < self.num_probes else 1, config.max_tables)
        self.tables = [self._build_table(gen) for _ in range(num_tables)]
        if config.num_tables is None and len(self) > 1:
            for probes in _PROBE_STEPS if adaptive else (self.num_probes,):
                self.num_probes = probes  # fewer probes first: one host sync per step
                self.estimated_recall = self._estimate_recall()
                if self.estimated_recall >= config.target_recall:
                    break
            while self.estimated_recall < config.target_recall and (
                len(self.tables) < config.max_tables
            ):  # one host sync per added table (a build-time decision)
                self.tables.append(self._build_table(gen))
                self.estimated_recall = self._estimate_recall()

    def _bf16_wanted(self, device: torch.device) -> bool:
        """Whether wide tiles are ranked in bfloat16 on ``device`` (``LSHConfig.bf16_scan``)."""
        if self._centre_tiles:  # float precision needs tiles centred: no bfloat16
            return False
        if self.config.bf16_scan is not None:
            return self.config.bf16_scan
        return bf16_native(device) and self._bf16_precise

    def _estimate_recall(self) -> float:
        """Recall@k_hint of about ``recall_sample`` indexed points, tie-aware.

        The sample is runs of ``tile_size`` points consecutive in the first table's tile order, so
        they share scans as the tiles of an all-kNN pass do; runs start at random places. Tiles
        differ (uniform 7-D points, runs of 96: the standard deviation of the estimate was 0.013
        with 2 random runs, 0.004 with 8 evenly spaced ones; 14-D, runs of 384: 0.009 with 1,
        0.006 with 2 evenly spaced), so there are at least two.
        """
        cfg, n = self.config, len(self)
        k = min(cfg.k_hint, n - 1)
        if self._recall_sample is None:  # the same sample and exact answer for every estimate
            tile = self.tile_size
            runs = max(2, round(min(cfg.recall_sample, n) / tile))
            gen = torch.Generator().manual_seed(cfg.seed + 104729)
            # evenly spaced from a random offset: the table's order is a space-filling order,
            # so the runs spread over the data (less variance than random starts)
            span = max(1, n - tile + 1)
            offset = float(torch.rand((), generator=gen))
            first = ((torch.arange(runs) + offset) * (span / runs)).long().clamp(max=span - 1)
            pos = (first[:, None] + torch.arange(min(tile, n))[None, :]).reshape(-1)
            t0 = self.tables[0]
            order = t0.perm if t0.tile_order is None else t0.tile_order
            ids = order[torch.unique(pos).to(self.device)]
            self._recall_sample = (ids, None)
        ids, exact = self._recall_sample
        qx = self._x[ids]
        *_, (d, found) = self._search_tables(qx, k + 1, False, self.num_probes)
        found = torch.where(found == ids[:, None], -1, found)  # the query itself does not count
        d = torch.where(found >= 0, d, float("inf")).sqrt_()
        if exact is None:
            exact = _exact_knn(self._x, self._x[ids], k, ids, self._bf16)[:, -1]  # (S,) k-th
            self._recall_sample = (ids, exact)
        bound = exact[:, None] * (1 + 1e-5) + 1e-12
        hits = ((found >= 0) & (d <= bound)).sum(1).clamp(max=k)
        return float(hits.sum()) / (k * ids.numel())

    # ------------------------------------------------------------------ build
    def _build_table(self, gen: torch.Generator) -> _Table:
        cfg, x = self.config, self._x
        n = x.shape[0]
        th = TableHash.draw(
            x.shape[1],
            self.num_hashes,
            self.bucket_width,
            None,  # weights are already applied to self._x
            cfg.spherical,
            cfg.sign_hashes,
            gen,
            x.dtype,
            orthogonal=cfg.orthogonal,
        ).to(x.device)
        g, frac = th.lsh(x)
        layout = CodeLayout.fit(g)
        code = layout.encode(g)
        key = universal_hash(g, th.coeffs)
        axis = None if self._reach is None else _prism_axis(th, cfg.spherical)
        along = None if axis is None else x @ axis.to(x.device, x.dtype)  # (N,)
        if along is not None:
            low, high = (float(v) for v in torch.aminmax(along))  # one host sync
            if high - low <= 2 * self.bucket_width:  # cells no longer along the axis than across
                along = None
        sec = morton_keys(frac) if along is None else along
        # Sort by (code words, position key): stable sorts from the least significant key up.
        perm = torch.sort(sec, stable=True).indices
        for w in range(code.shape[1] - 1, -1, -1):
            perm = perm[torch.sort(code[perm, w], stable=True).indices]
        code_sorted = code[perm]
        new = torch.ones(n, dtype=torch.bool, device=x.device)
        if n > 1:
            new[1:] = (code_sorted[1:] != code_sorted[:-1]).any(1)
        start = torch.nonzero(new).squeeze(1)  # one host sync: the number of buckets
        count = torch.diff(start, append=start.new_tensor([n]))
        m = th.num_pstable  # buckets in Hilbert order of their p-stable cells (cell_hilbert),
        # keyed once per bucket (a bucket's points share their cell), ties in code order
        hk = cell_hilbert(g[perm[start], :m] - layout.low[:m], layout.radix[:m])
        if hk is not None:
            by = torch.sort(hk, stable=True).indices
            start, count = start[by], count[by]
            perm = perm[_expand_windows(start[None], count[None], n, n).view(-1)]
            start = torch.cumsum(count, 0) - count
            code_sorted = code[perm]
            new = torch.zeros(n, dtype=torch.bool, device=x.device)
            new[start] = True
        bpos = torch.cumsum(new, 0) - 1
        bucket_code = code_sorted[start]
        bucket_key = key[perm[start]]
        # Buckets grouped by key: a chain per unique key (length > 1 only on hash collisions).
        key_sorted, chain = torch.sort(bucket_key, stable=True)
        knew = torch.ones_like(key_sorted, dtype=torch.bool)
        knew[1:] = key_sorted[1:] != key_sorted[:-1]
        group_start = torch.nonzero(knew).squeeze(1)
        group_size = torch.diff(group_start, append=group_start.new_tensor([chain.numel()]))
        unique_keys = key_sorted[group_start]
        cuckoo = CuckooTable.build(
            unique_keys,
            num_subtables=cfg.cuckoo_subtables,
            load_factor=cfg.cuckoo_load,
            seed=cfg.seed + len(self.stats.buckets),
            check_unique=False,
        )
        max_group = int(group_size.max())
        max_count = int(count.max())
        sec = sec[perm]
        prism = {}
        if along is not None:
            nb = start.numel()
            # steps of a tenth of W along the axis, fewer where the table would outgrow 4 N
            steps = max(1, min(math.ceil((high - low) / (0.1 * self.bucket_width)), 4 * n // nb))
            step = (high - low) / steps
            at = torch.floor((sec - low) / step).clamp_(0, steps - 1).to(torch.int64)
            below = torch.zeros(nb * (steps + 1), dtype=torch.int64, device=x.device)
            below.index_add_(0, bpos * (steps + 1) + at + 1, torch.ones_like(at))
            below = below.view(nb, steps + 1).cumsum_(1)
            segment = _SEGMENT * self.bucket_width
            segs = max(1, min(1 << 16, math.ceil((high - low) / segment)))
            prism = dict(
                axis=axis.to(x.device, x.dtype), below=below, axis_low=low, step=step,
                segment=segment, num_segments=segs,
            )  # fmt: skip
            # (cell, segment) pairs are runs of the sorted points: key each run once
            seg = torch.floor((sec - low) / segment).clamp_(0, segs - 1).to(torch.int64)
            pnew = new.clone()
            pnew[1:] |= seg[1:] != seg[:-1]
            pstart = torch.nonzero(pnew).squeeze(1)
            pcount = torch.diff(pstart, append=pstart.new_tensor([n]))
            tk = _prism_tile_key(g[perm[pstart]], seg[pstart], layout, m, segs)
            if tk is not None:
                by = torch.sort(tk, stable=True).indices
                at = _expand_windows(pstart[by][None], pcount[by][None], n, n).view(-1)
                prism["tile_order"] = perm[at]
        st = self.stats
        st.buckets.append(int(start.numel()))
        st.max_bucket.append(max_count)
        st.key_collisions.append(int(start.numel() - group_start.numel()))
        st.cuckoo_rounds.append(cuckoo.rounds)
        return _Table(
            th, layout, perm, sec, bpos, start, count, bucket_code, chain, group_start,
            group_size, cuckoo, max_group, max_count, **prism,
        )  # fmt: skip

    # ------------------------------------------------------------------ public
    @property
    def device(self) -> torch.device:
        return self.points.device

    def __len__(self) -> int:
        return self.points.shape[0]

    def to(self, device: torch.device | str) -> LSHIndex:
        """A copy of the index on ``device`` (same tables, so the same results where both
        devices scan in the same precision: see ``LSHConfig.bf16_scan``)."""
        other = object.__new__(LSHIndex)
        other.config = self.config
        other.weights = None if self.weights is None else self.weights.to(device)
        other.points = self.points.to(device)
        other._shift = self._shift.to(device)
        other._x = self._x.to(device)
        other._centre_tiles = self._centre_tiles
        other._reach = self._reach
        other._bf16_precise = self._bf16_precise
        other._bf16 = self._bf16_wanted(torch.device(device))
        other.num_hashes = self.num_hashes
        other.num_probes = self.num_probes
        other.tile_size = self.tile_size
        other.bucket_budget = self.bucket_budget
        other.intrinsic_dim = self.intrinsic_dim
        other.bucket_width = self.bucket_width
        other.estimated_recall = self.estimated_recall
        other._recall_sample = None
        other.stats = self.stats
        other.tables = [t.to(device) for t in self.tables]
        return other

    def query(self, queries: torch.Tensor, k: int) -> KNNResult:
        """Approximate k nearest indexed points of each query.

        Args:
            queries: (Q, D) on the index's device, same dtype as the points.
            k: neighbours per query (>= 1; rows are padded beyond what was found).
        Returns:
            KNNResult with (Q, k) dists and idx, nearest first.
        """
        queries = check_queries(queries, "LSHIndex.query(queries)", self.points)
        k = check_positive_int(k, "LSHIndex.query(k)")
        qx = queries if self.weights is None else queries * self.weights
        cfg = self.config
        probes = 2 * self.num_probes if cfg.query_probes is None else cfg.query_probes
        return self._search(qx - self._shift, k, exclude_self=False, probes=probes)

    def all_knn(self, k: int) -> KNNResult:
        """Approximate k nearest neighbours of every indexed point, the point itself excluded.

        Args:
            k: 1 <= k < N.
        Returns:
            KNNResult with (N, k) dists and idx.
        """
        k = check_positive_int(k, "LSHIndex.all_knn(k)", upper=len(self) - 1)
        *_, (d2, idx) = self._search_tables(self._x, k, True, self.num_probes)
        if self.config.reverse_neighbours:
            d2, idx = add_reverse(d2, idx)
        return finalize(d2, idx)

    def all_knn_by_tables(self, k: int) -> Iterator[KNNResult]:
        """``all_knn(k)`` after 1, 2, ..., L tables: how quality grows with L (the paper's
        Fig. 4) at the cost of one all-kNN pass."""
        k = check_positive_int(k, "LSHIndex.all_knn_by_tables(k)", upper=len(self) - 1)
        for d2, idx in self._search_tables(self._x, k, True, self.num_probes):
            if self.config.reverse_neighbours:
                d2, idx = add_reverse(d2, idx)
            yield finalize(d2, idx)

    # ------------------------------------------------------------------ search
    def _search(self, qx: torch.Tensor, k: int, exclude_self: bool, probes: int) -> KNNResult:
        if qx.shape[0] == 0:
            return empty_result(0, k, self.points)
        *_, (d2, idx) = self._search_tables(qx, k, exclude_self, probes)
        return finalize(d2, idx)

    def _search_tables(self, qx: torch.Tensor, k: int, exclude_self: bool, probes: int):
        """Yield the (Q, k) exact squared distances and ids found after each table in turn
        (the autotuner reads prefixes)."""
        best_d = best_i = None
        for table in self.tables:
            d, i = self._search_table(table, qx, k, exclude_self, probes)
            best_d, best_i = (d, i) if best_d is None else _merge(best_d, best_i, d, i, k)
            yield best_d, best_i

    def _search_table(
        self, t: _Table, qx: torch.Tensor, k: int, exclude_self: bool, probes: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The k best candidates of every query in one table: (Q, k) squared dists and ids.

        Queries are taken in tiles of ``tile_size`` consecutive queries in the table's order
        (same or neighbouring cells). A tile scans the union of its members' probed windows, and
        its distances are one batched matrix product; tiles of similar width are batched.
        With ``exclude_self`` the queries are the indexed points (``qx`` is ``self._x``), each
        without itself.
        """
        cfg = self.config
        q_count = qx.shape[0]
        tile = self.tile_size
        p1 = 1 + (probes if t.hash.num_pstable else 0)
        contiguous = exclude_self and t.tile_order is None  # queries read from xs in order
        if exclude_self:
            order = t.perm if t.tile_order is None else t.tile_order
        else:
            order = _table_order(t, qx)
        n_pts = t.perm.numel()
        xs = self._x[t.perm]
        # points with their squared norms, and a last row that padding slots read: norm inf
        xs = torch.cat([xs, xs.square().sum(1, keepdim=True)], 1)
        xs = torch.cat([xs, xs.new_zeros(1, xs.shape[1])])
        xs[-1, -1] = float("inf")
        xs16 = _bf16_points(xs) if self._bf16 else None
        members = max(tile, (cfg.memory_budget // (p1 * 160)) // tile * tile)
        work = None  # the distance blocks' buffer, reused: fresh large blocks cost page faults
        # one spare row takes the padding rows' results (no masked writes)
        out_d = qx.new_full((q_count + 1, k), float("inf"))
        out_i = torch.full((q_count + 1, k), -1, dtype=torch.int64, device=qx.device)
        for s in range(0, q_count, members):
            rows = order[s : s + members]
            pad = (-rows.numel()) % tile
            if pad:
                rows = torch.cat([rows, rows.new_full((pad,), -1)])
            nt = rows.numel() // tile
            if contiguous:  # all-kNN: the queries are the points, in the table's order
                q = xs[s : s + rows.numel() - pad, :-1]
                q = torch.cat([q, q.new_zeros(pad, q.shape[1])]) if pad else q
            else:
                q = qx[rows.clamp(min=0)]
            start, length, home = self._tile_probes(t, q, rows, tile, probes)  # (NT, U), (NT, T)
            width = length.sum(1)
            by_width = torch.argsort(width)
            widths = width[by_width].tolist()  # one host sync: plan the batches of tiles
            per_col = (qx.shape[1] + tile + 3) * qx.element_size()
            # batches of a few MB: the distance block then stays in cache for its selection
            block = min(cfg.memory_budget, _BLOCK_BYTES)
            plan = _plan_batches(widths, block // per_col)
            need = max(((hi - lo) * tile * _pad64(widths[hi - 1]) for lo, hi in plan), default=0)
            if work is None or work.numel() < need:
                work = qx.new_empty(need)
            for lo, hi in plan:
                sel = by_width[lo:hi]
                colpos = _expand_windows(start[sel], length[sel], _pad64(widths[hi - 1]), n_pts)
                d, i = self._tile_topk(
                    t, xs, xs16, q.view(nt, tile, -1)[sel], rows.view(nt, tile)[sel],
                    None if home is None else home[sel], colpos, k, exclude_self, work,
                )  # fmt: skip
                rw = rows.view(nt, tile)[sel].reshape(-1)
                rw = torch.where(rw >= 0, rw, q_count)
                out_d[rw] = d
                out_i[rw] = i
        return out_d[:q_count], out_i[:q_count]

    def _tile_probes(
        self, t: _Table, q: torch.Tensor, rows: torch.Tensor, tile: int, probes: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """The windows each tile scans: its members' probed cells, each cell once.

        Args:
            q: (NT * T, D) the queries in tile order; rows: (NT * T,) their ids, -1 for padding.
        Returns:
            start, length: (NT, U) windows (length 0 for repeats and empty cells), and, where
            ``probes`` is 0 (the paper's scheme), the own bucket of every member (NT, T) (-1 if
            its cell holds no indexed point; None otherwise).
        """
        budget = self.bucket_budget
        code, key, ok, frac, moves = _probe_codes(t, q, probes)  # (P1, R, words), (P1, R)
        ok &= (rows >= 0)[None, :]
        p1, r, words = code.shape
        nt, u = r // tile, tile * p1
        if words == 1 and probes > 0 and t.axis is None and t.layout.span <= _MAP_SPAN * u:
            return self._tile_cells_by_map(t, code[..., 0], ok, frac, moves, tile)
        # Cells are the same exactly when their codes are: sort each tile's probes by code and
        # look up every distinct cell once (members share most of their probes).
        by = code[..., 0] if words == 1 else key  # multi-word codes: group by key, then bucket
        # member-major rows (NT, T * P1), one entry of each cell kept: torch.sort is not
        # stable, so among equal codes which member's is the sort's (fixed on a device; the
        # presence map keeps the first member's)
        by = torch.where(ok, by, _NO_KEY).view(p1, nt, tile).permute(1, 2, 0)
        skey, o = torch.sort(by.reshape(nt, u).contiguous(), dim=1)
        first = skey != _NO_KEY
        first[:, 1:] &= skey[:, 1:] != skey[:, :-1]
        # flat (P1, R) id of each sorted slot: probe o % P1 of member o // P1 of its tile
        member = torch.arange(nt, device=q.device)[:, None] * tile + torch.div(
            o, p1, rounding_mode="floor"
        )
        all_entries = (o % p1) * r + member
        entry = all_entries[first]  # (E,) flat ids of the distinct cells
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
            entry = all_entries.gather(1, o2)[first]
            bucket = srt[first]
        home = None
        if need_home:  # own bucket of each member (its probe 0)
            home = torch.empty_like(o).view(-1)
            home[all_entries.view(-1)] = sorted_bucket
            home = home.view(p1, r)[0].view(nt, tile)
        b = bucket.clamp(min=0)
        start = t.start[b]
        count = torch.where(bucket >= 0, t.count[b], 0)
        rel = None
        if t.axis is not None:
            rel = ((q @ t.axis - t.axis_low) / t.step).view(nt, tile)  # in steps along the axis
            steps = t.below.shape[1] - 1
            flat = t.below.view(-1)
            row0 = b * (steps + 1)  # each distinct cell's row of step counts
        if rel is not None and not need_home:
            # A prism cell is unbounded along its axis, but a member's neighbour nearer than
            # the reach lies within the reach of the member along it: scan each cell only
            # there, from the lowest member minus the reach to the highest plus it (rounded
            # out to whole steps).
            reach = self._reach / t.step
            valid = (rows >= 0).view(nt, tile)
            low = torch.where(valid, rel, float("inf")).amin(1) - reach
            high = torch.where(valid, rel, float("-inf")).amax(1) + reach
            low = torch.floor(low).clamp_(0, steps).to(torch.int64)
            high = (torch.floor(high) + 1).clamp_(0, steps).to(torch.int64)
            et = torch.div(entry % r, tile, rounding_mode="floor")  # tile of each distinct cell
            start = t.start[b] + flat[row0 + low[et]]
            count = torch.where(bucket >= 0, flat[row0 + high[et]] - flat[row0 + low[et]], 0)
        if t.max_count > budget and t.hash.num_pstable > 0:
            # Only overfull buckets need the member's position (one host sync).
            big = torch.nonzero(count > budget).squeeze(1)
            if big.numel():
                row = entry[big] % r
                if rel is not None:  # centred on the member's position along the axis
                    at = torch.floor(rel.view(-1)[row]).clamp_(0, steps).to(torch.int64)
                    centre = t.start[b[big]] + flat[row0[big] + at] - budget // 2
                    lowest = start[big]
                    highest = lowest + count[big] - budget
                    start[big] = torch.minimum(torch.maximum(centre, lowest), highest)
                else:  # centred on its Morton position in the cell
                    col = torch.div(entry[big], r, rounding_mode="floor")
                    target = morton_keys(_probe_frac(frac, moves, row, col))
                    start[big] = _window_start(t, start[big], count[big], target, budget)
        # left-aligned: a tile's distinct cells first, so later passes skip the repeats
        rank = torch.cumsum(first, 1) - 1
        width = max(1, int(rank[:, -1].max()) + 1) if nt else 1  # one host sync
        tr, tc = torch.nonzero(first, as_tuple=True)
        out_start, out_len = _pack_windows(nt, width, tr, rank[tr, tc], start, count, budget)
        return out_start, out_len, home

    def _tile_cells_by_map(
        self,
        t: _Table,
        code: torch.Tensor,
        ok: torch.Tensor,
        frac: torch.Tensor,
        moves: tuple[torch.Tensor, torch.Tensor] | None,
        tile: int,
    ) -> tuple[torch.Tensor, torch.Tensor, None]:
        """``_tile_probes``' distinct cells per tile by a (tile, code) presence map instead of a
        sort, where one-word codes span few values (``_MAP_SPAN``; 50k uniform 14-D points:
        32,768 codes, 12,672 probes per tile): one fill and one ``nonzero`` give them in
        (tile, code) order, keys are decoded from the codes, and only overfull cells look up
        a member for their window (the first member of the tile, in tile order, to probe it).
        Host syncs: the ``nonzero`` of the map, the width, and two where buckets overflow (as
        many as the sort path's).

        Args:
            code: (P1, R) one-word codes of every member's probes; ok: (P1, R) in range and a
                real member; frac, moves: as ``_probe_codes`` returns them.
        """
        budget = self.bucket_budget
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
        pos = torch.nonzero(present).squeeze(1)  # (E,) distinct (tile, cell), in that order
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
        per_tile = torch.bincount(et, minlength=nt)
        rank = torch.arange(et.numel(), device=dev) - (torch.cumsum(per_tile, 0) - per_tile)[et]
        width = max(1, int(per_tile.max())) if nt else 1  # one host sync
        out_start, out_len = _pack_windows(nt, width, et, rank, start, count, budget)
        return out_start, out_len, None

    def _tile_topk(
        self,
        t: _Table,
        xs: torch.Tensor,
        xs16: torch.Tensor | None,
        q: torch.Tensor,
        rows: torch.Tensor,
        home: torch.Tensor,
        colpos: torch.Tensor,
        k: int,
        exclude_self: bool,
        work: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per member of each tile, the k nearest of the tile's columns.

        ``xs`` (N + 1, D + 1) holds the (shifted, weighted) points in the table's sorted order,
        with their squared norms as a last column, then a padding row of norm inf.

        Args:
            q: (NT, T, D) the queries; rows: (NT, T) their ids (-1: padding); home: (NT, T)
                their own bucket, for the paper's scheme (no probes; None otherwise).
            colpos: (NT, C) sorted positions scanned by each tile (N: padding, the last row
                of ``xs``).
            work: a buffer of at least NT * T * C elements for the distance block.
        Returns:
            (NT * T, k) exact squared distances and point ids, in no particular order: the
            k nearest by the matrix-product form (wide tiles: its best groups, re-ranked
            exactly).
        """
        tile = rows.shape[1]
        width = colpos.shape[1]
        n_pts = t.perm.numel()
        extra = 1 if exclude_self else 0  # the point itself is among its candidates
        kk = min(k + extra, width)
        # A tile whose block alone overflows the cache is computed in slices of its rows, each
        # in the same cache-sized buffer and reduced to its group minima (smallest_k's first
        # pass) while in cache; the best groups' columns are then measured exactly. (Measured
        # on 14-D tiles of 35 MB: faster; on 7-D tiles of 4-8 MB: no faster.)
        wide = tile * width * work.element_size() > _SLICE_ABOVE and _narrows(width, kk, _GROUP)
        if wide and xs16 is not None and home is None:
            pos, d = self._wide_bf16(xs, xs16, q, colpos, kk, work)
        else:
            pos, d = self._tile_float(t, xs, q, home, colpos, kk, work, wide)
        pos = pos.clamp(max=n_pts - 1)
        i = torch.where(torch.isinf(d), -1, t.perm[pos])
        if extra:
            i, d = _drop_self(i, d, rows.reshape(-1), k)
        if i.shape[1] < k:
            fill = k - i.shape[1]
            d = torch.cat([d, d.new_full((d.shape[0], fill), float("inf"))], 1)
            i = torch.cat([i, i.new_full((i.shape[0], fill), -1)], 1)
        return d, i

    def _tile_float(
        self,
        t: _Table,
        xs: torch.Tensor,
        q: torch.Tensor,
        home: torch.Tensor | None,
        colpos: torch.Tensor,
        kk: int,
        work: torch.Tensor,
        wide: bool,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``_tile_topk``'s candidates in the points' dtype: (NT * T, kk) sorted positions and
        exact squared distances (inf: none)."""
        nt, tile = q.shape[:2]
        width = colpos.shape[1]
        n_pts = t.perm.numel()
        inf = float("inf")
        tile_of = (torch.arange(nt * tile, device=q.device) // tile)[:, None]
        b = xs.index_select(0, colpos.view(-1)).view(nt, width, -1)  # (NT, C, D + 1)
        a = q  # (NT, T, D)
        if self._centre_tiles:  # distances of nearby points, computed near the origin
            centre = a[:, :1, :]
            a = a - centre
            pts = b[..., :-1] - centre
            b = torch.cat([pts, pts.square().sum(-1, keepdim=True)], -1)
            b[..., -1].masked_fill_(colpos == n_pts, inf)
        # [-2a, 1] . [b, |b|^2] = |b|^2 - 2 a.b ranks a row's columns like |a - b|^2 in one
        # matrix product; the k kept are then measured exactly.
        a_aug = torch.cat([a * -2.0, torch.ones_like(a[..., :1])], -1)
        bt = b.transpose(1, 2)
        if home is not None:  # the paper's scheme: only the query's own bucket
            bpos = torch.cat([t.bpos, t.bpos.new_full((1,), -2)])  # padding: no bucket
            col_bucket = bpos[colpos][:, None, :]
        # exact distances of kept columns from the tile's rows (in cache; a gather of the
        # points in their original order misses it at a million points)
        rows_of = b.view(-1, b.shape[-1])
        if wide:
            ng = width // _GROUP
            mins = a.new_empty(nt, tile, ng)
            step = max(1, _SLICE_BYTES // (width * work.element_size()))
            for ti in range(nt):
                for r0 in range(0, tile, step):
                    m = mins[ti, r0 : r0 + step]
                    part = work[: m.shape[0] * width].view(m.shape[0], width)
                    torch.mm(a_aug[ti, r0 : r0 + step], bt[ti], out=part)
                    if home is not None:
                        part.masked_fill_(col_bucket[ti] != home[ti, r0 : r0 + step, None], inf)
                    torch.amin(part.view(m.shape[0], _GROUP, ng), 1, out=m)
            gi = smallest_k(mins.view(nt * tile, ng), kk, sorted=False)[1]
            flat = tile_of * width + _group_columns(gi, ng, _GROUP)  # (R, C') in (NT * C)
            dc = _exact_rows(rows_of, flat, a.reshape(nt * tile, -1))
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
            d = torch.where(
                torch.isinf(d), inf, _exact_rows(rows_of, flat, a.reshape(nt * tile, -1))
            )
        return colpos.view(-1)[flat], d

    def _wide_bf16(
        self,
        xs: torch.Tensor,
        xs16: torch.Tensor,
        q: torch.Tensor,
        colpos: torch.Tensor,
        kk: int,
        work: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``_tile_topk``'s candidates of wide tiles ranked in bfloat16 (``bf16_scan``):
        (NT * T, kk) sorted positions and exact squared distances (inf: none).

        The bfloat16 product of ``_bf16_queries`` and ``_bf16_points`` rows is the squared
        distance, >= 0 up to rounding: its bit patterns then sort like int16 (the few rounded
        below 0 sort below every positive one), so ``smallest_k`` narrows on int16. Rounding
        can reorder near ties, so ``_BF16_MARGIN`` groups and columns more than needed go on
        to the exact measure.
        """
        nt, tile = q.shape[:2]
        rows = nt * tile
        width = colpos.shape[1]
        lhs = _bf16_queries(q)  # (NT, T, D + 4)
        rhs = xs16.index_select(0, colpos.view(-1)).view(nt, width, -1).transpose(1, 2)
        # one product per batch (wide tiles come one or two to a batch: 14-D tiles of 384 x
        # 18k columns, 14 MB): faster than slices of rows, with fewer, larger selections
        vals = work.view(torch.bfloat16)[: rows * width].view(nt, tile, width)
        torch.bmm(lhs, rhs, out=vals)
        keep = min(kk + _BF16_MARGIN, width)
        c = smallest_k(vals.view(torch.int16).view(rows, width), keep, sorted=False)[1]
        tile_of = (torch.arange(rows, device=q.device) // tile)[:, None]
        pos = colpos.view(-1)[tile_of * width + c]  # (R, keep)
        # exact, from the points in the table's order (they fit in cache at these sizes)
        dc = _exact_rows(xs, pos, q.reshape(rows, -1))
        dc.masked_fill_(pos == xs.shape[0] - 1, float("inf"))  # padding
        d, jc = torch.topk(dc, kk, dim=1, largest=False, sorted=False)
        return pos.gather(1, jc), d

    def __repr__(self) -> str:
        return (
            f"LSHIndex(n={len(self)}, dim={self.points.shape[1]}, tables={len(self.tables)}, "
            f"hashes={self.num_hashes}, width={self.bucket_width:.4g}, "
            f"probes={self.num_probes}, "
            + (
                ""
                if self.estimated_recall is None
                else f"estimated_recall={self.estimated_recall:.3f}, "
            )
            + f"device={self.device})"
        )


# ---------------------------------------------------------------------- helpers


def estimate_scale(
    x: torch.Tensor, k: int, *, seed: int = 0, sample: int = 256
) -> tuple[float, float]:
    """Median distance to the k-th nearest neighbour and the intrinsic dimension, from a sample.

    For large N the neighbours are searched in a random subset of m points and the j-th
    neighbour there stands for the k-th of all N (j = k m / N, rounded, at least 1), scaled by
    the ratio of the two medians: the j-th neighbour's ball holds about j - 1/3 points in
    volume (the median of a Gamma(j) law), so its radius is scaled by
    ((k - 1/3) m / ((j - 1/3) N)) ** (1 / dimension) — at N = 10**6, j = 1 and a ratio of
    1.05, where the unscaled radius left the bucket width 5% short. The
    intrinsic dimension is the maximum-likelihood estimate of Levina & Bickel (2004) over the
    sample's nearest neighbours (averaged as MacKay & Ghahramani suggest): data on a
    6-dimensional manifold embedded in 12 dimensions, like SE(3) configurations, reads as 6.
    """
    n = x.shape[0]
    if n <= 2:
        return 1.0, float(x.shape[1])
    gen = torch.Generator().manual_seed(seed + 7919)
    order = torch.randperm(n, generator=gen).to(x.device)
    m = min(n, 65536)
    if m == n:
        j = min(k, n - 1)
        qs = x[order[: min(sample, n)]]
        jj = min(max(j, 10), n - 1)
        near = _exact_knn(x, qs, jj, order[: qs.shape[0]])
    else:
        j = max(1, round(k * m / n))
        base = x[order[:m]]
        qs = x[order[m : m + sample]]
        jj = min(max(j, 10), m)
        near = _exact_knn(base, qs, jj)
    d = near[:, j - 1]
    d = d[torch.isfinite(d)]
    r = float(d.median()) if d.numel() else 0.0
    # Levina-Bickel: 1 / d_i = mean over l < K of log(r_K / r_l), K = jj neighbours
    ok = torch.isfinite(near).all(1) & (near[:, 0] > 0)
    if bool(ok.any()) and near.shape[1] > 2:
        logs = torch.log(near[ok, -1:] / near[ok, :-1]).mean(1)
        dim = float(1.0 / logs.mean().clamp(min=1e-6))
    else:
        dim = float(x.shape[1])
    dim = min(dim, float(x.shape[1]))
    if r <= 0.0:  # duplicated points: fall back on the spread of the data
        spread = float((x.amax(0) - x.amin(0)).norm())
        r = spread / max(1.0, n ** (1.0 / max(1, x.shape[1]))) if spread > 0 else 1.0
    elif m < n:
        ratio = _gamma_median(k) * m / (_gamma_median(j) * n)
        r *= ratio ** (1.0 / max(dim, 1.0))
    return r, dim


def _gamma_median(a: float) -> float:
    """Median of a Gamma(a, 1) law (a >= 1), to within 1%: a - 1/3 + 8 / (405 a)."""
    return a - 1.0 / 3.0 + 8.0 / (405.0 * a)


def _exact_knn(
    x: torch.Tensor,
    q: torch.Tensor,
    k: int,
    self_ids: torch.Tensor | None = None,
    bf16: bool = False,
) -> torch.Tensor:
    """(Q, k) exact distances, ascending, from each query to its k nearest points of ``x``
    (N >= k), query ``i`` not counting point ``self_ids[i]`` (itself).

    Brute force like :func:`knn_brute`, for the estimates of every build: one matrix product
    of [-2 q, 1] and [x, |x|^2] (about five times faster than ``addmm`` with a broadcast norm
    row and a transposed operand), candidates by :func:`smallest_k`, re-ranked exactly. With
    ``bf16`` the product is ``_bf16_queries`` by ``_bf16_points`` (the squared distances,
    ranked as int16) and 24 candidates beyond k are re-ranked: at the estimate's neighbour
    distances (14-D, 50k points) 24 points span ~0.1 of squared distance, bfloat16's rounding
    ~0.003.
    """
    n = x.shape[0]
    extra = 0 if self_ids is None else 1
    take = min(k + (24 if bf16 else 8) + extra, n)  # a margin for the matrix-product form
    pad = (-n) % 512  # columns of norm inf, so that smallest_k can group the columns
    xa = torch.cat([x, x.square().sum(1, keepdim=True)], 1)
    xa = torch.cat([xa, xa.new_zeros(pad, xa.shape[1])])
    xa[n:, -1] = float("inf")
    if bf16:
        xa = _bf16_points(xa)
    xa_t = xa.T.contiguous()  # (D + 1, N + pad), bfloat16: (D + 4, N + pad)
    rows = max(1, _BLOCK_BYTES // ((n + pad) * x.element_size()))
    block = xa.new_empty(min(rows, q.shape[0]), n + pad)
    out = []
    for s in range(0, q.shape[0], rows):
        qs = q[s : s + rows]
        if bf16:
            d2 = torch.mm(_bf16_queries(qs), xa_t, out=block[: qs.shape[0]]).view(torch.int16)
        else:
            qa = torch.cat([qs * -2.0, torch.ones_like(qs[:, :1])], 1)
            d2 = torch.mm(qa, xa_t, out=block[: qs.shape[0]])
        keep = None
        if self_ids is not None:
            own = self_ids[s : s + rows]
            d2[torch.arange(qs.shape[0], device=x.device), own] = (
                torch.iinfo(torch.int16).max if bf16 else float("inf")
            )
            keep = own[:, None]
        cand = smallest_k(d2, take, sorted=False)[1]
        bad = cand >= n if keep is None else (cand >= n) | (cand == keep)
        d = exact_distances(qs, x, cand.masked_fill_(bad, -1))
        out.append(torch.topk(d, k, dim=1, largest=False, sorted=True).values)
    return torch.cat(out)


@lru_cache(maxsize=64)
def _template(m: int, count: int) -> torch.Tensor:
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
    """``_template(m, count)`` on ``device``, and its sets by size: per size, (ids, parent,
    last) — set ``ids[i]`` is set ``parent[i]`` plus the sorted side ``last[i]``, sets counted
    from 1 (0: the home cell, the parent of single sides). Every subset of a template set
    scores lower, so it is in the template too. Cached per device: no host-to-device copy per
    search."""
    tmpl = _template(m, count)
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


def _probe_codes(
    t: _Table, q: torch.Tensor, num_probes: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Exact codes, keys and in-range flags of each query's own cell and its probes.

    Query-directed multi-probe (Lv et al. 2007): a probe moves some p-stable coordinates of
    ``g`` by -1 or +1; its score is the sum of squared distances (in units of W) from the
    query's projections to the boundaries it crosses, and each query takes its ``num_probes``
    best. The probes follow a fixed template over the query's *sorted* boundary distances,
    ranked by their expected score (re-ranking by the exact score gained no recall in our
    measurements). Code and key are linear in ``g``, so a probe's are the home cell's plus the
    changes of the moved coordinates.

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
    it crossed. ``frac`` and ``moves`` as ``_probe_codes`` returns them."""
    pfrac = frac[row]
    if moves is None:
        return pfrac
    tmpl, order = moves
    chosen = tmpl[(col - 1).clamp(min=0)].to(torch.bool) & (col > 0)[:, None]
    m = pfrac.shape[1]
    side = torch.zeros_like(chosen).scatter_(1, order[row], chosen)  # by side
    return torch.where(side[:, :m], 1 - 1e-6, torch.where(side[:, m:], 0.0, pfrac))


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


def _resolve(t: _Table, code: torch.Tensor, key: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    """Bucket id of each cell given by exact ``code`` (..., words) and key (...), or -1.

    The cuckoo table maps the key to its chain of buckets; the bucket whose exact code matches
    is the cell's (key collisions of the universal hash are filtered here).
    """
    group, found = t.cuckoo.lookup(key)
    return _walk_chain(t, code, torch.where(found & ok, group, -1))


def _walk_chain(t: _Table, code: torch.Tensor, group: torch.Tensor) -> torch.Tensor:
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
    t: _Table, start: torch.Tensor, count: torch.Tensor, target: torch.Tensor | None, budget: int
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


def _merge(
    d0: torch.Tensor, i0: torch.Tensor, d1: torch.Tensor, i1: torch.Tensor, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Merge two (Q, k) candidate lists (each duplicate-free) into the k best distinct."""
    dup = ((i1[:, :, None] == i0[:, None, :]) & (i1[:, :, None] >= 0)).any(-1)
    d1 = d1.masked_fill(dup, float("inf"))
    d = torch.cat([d0, d1], 1)
    i = torch.cat([i0, i1], 1)
    best, j = torch.topk(d, k, dim=1, largest=False, sorted=False)
    return best, torch.where(torch.isinf(best), -1, i.gather(1, j))


def _table_order(t: _Table, qx: torch.Tensor) -> torch.Tensor:
    """Queries sorted like the table's points (tile order): by own bucket (absent cells
    first), then Morton; for prism cells in Hilbert order of (cell, segment along the axis),
    then along it."""
    if t.tile_order is not None:
        g, _ = t.hash.lsh(qx)
        along = qx @ t.axis
        seg = torch.floor((along - t.axis_low) / t.segment)
        seg = seg.clamp_(0, t.num_segments - 1).to(torch.int64)
        key = _prism_tile_key(g, seg, t.layout, t.hash.num_pstable, t.num_segments)
        order = torch.sort(along).indices  # within a (cell, segment) pair along the axis
        return order[torch.sort(key[order], stable=True).indices]
    code, key, ok, frac, _ = _probe_codes(t, qx, 0)
    bucket = _resolve(t, code, key, ok)[0]
    order = torch.sort(morton_keys(frac), stable=True).indices
    return order[torch.sort(bucket[order], stable=True).indices]


# Tiles of prism cells cut the axis into segments of this many bucket widths: tiles of 96 in
# 7-D then span less of it (1M uniform points, reach 0.7: 7,922 candidates per tile at 0.3,
# 8,593 at 0.5 and 7,667 at 0.2, recall 0.966, 0.966 and 0.963).
_SEGMENT = 0.3


def _prism_axis(th: TableHash, spherical: tuple[tuple[int, int], ...]) -> torch.Tensor | None:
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


def _prism_tile_key(
    g: torch.Tensor, seg: torch.Tensor, layout: CodeLayout, m: int, num_segments: int
) -> torch.Tensor | None:
    """Hilbert keys (P,) of (p-stable cell, segment along the prism axis) pairs, the cells
    clamped into the indexed range: the tile order."""
    cells = torch.minimum((g[:, :m] - layout.low[:m]).clamp(min=0), layout.radix[:m] - 1)
    radix = torch.cat([layout.radix[:m], layout.radix.new_tensor([num_segments])])
    return cell_hilbert(torch.cat([cells, seg[:, None]], 1), radix)


def bf16_native(device: torch.device) -> bool:
    """Whether ``device`` is a CPU with bfloat16 dot-product instructions (AVX512-BF16 or AMX),
    where bfloat16 matrix products are several times faster than float32 ones (this machine's
    (384, 18) x (18, 22016) products: 1.4-2.7 ms against 3.9-13 ms)."""
    if device.type != "cpu":
        return False
    try:
        caps = torch.cpu.get_capabilities()
    except (AttributeError, RuntimeError):
        return False
    return bool(caps.get("avx512_bf16") or caps.get("amx_bf16"))


def _bf16_points(xs: torch.Tensor) -> torch.Tensor:
    """(N + 1, D + 1) points with squared norms (``_search_table``'s ``xs``) -> bfloat16
    (N + 1, D + 4) rows [x, 1, 1, n_hi, n_lo], n_hi + n_lo the squared norm (split so that it
    loses less than the products; the padding row's is inf)."""
    hi, lo = _bf16_split(xs[:, -1:])
    one = torch.ones_like(hi)
    return torch.cat([xs[:, :-1].bfloat16(), one, one, hi, lo], 1)


def _bf16_queries(q: torch.Tensor) -> torch.Tensor:
    """(..., D) queries -> bfloat16 (..., D + 4) rows [-2 q, n_hi, n_lo, 1, 1], whose product
    with a ``_bf16_points`` row is the squared distance."""
    hi, lo = _bf16_split(q.square().sum(-1, keepdim=True))
    one = torch.ones_like(hi)
    return torch.cat([(q * -2.0).bfloat16(), hi, lo, one, one], -1)


def _bf16_split(v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``v`` as bfloat16 hi + lo (its rounding remainder; 0 where v is inf)."""
    hi = v.bfloat16()
    return hi, torch.where(torch.isinf(v), 0.0, v - hi.to(v.dtype)).bfloat16()


def _exact_rows(table: torch.Tensor, at: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """(R, C) exact squared distances from queries a (R, D) to the rows ``at`` (R, C) of
    ``table`` (N', D + 1: points, then a column it ignores). One index_select of whole rows:
    ~3x faster than indexing a 3-D block by (tile, column) pairs."""
    rows = table.index_select(0, at.view(-1)).view(*at.shape, -1)[..., :-1]
    return (rows - a[:, None, :]).square_().sum(-1)


def _pad64(width: int) -> int:
    return -(-width // 64) * 64


def _plan_batches(widths: list[int], budget_cols: int) -> list[tuple[int, int]]:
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


def _expand_windows(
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


def smallest_k(
    d: torch.Tensor,
    k: int,
    group: int = _GROUP,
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
    if not _narrows(w, k, group):
        return torch.topk(d, k, dim=1, largest=False, sorted=sorted)
    ng = w // group
    mins = d.view(r, group, ng).amin(1)
    # the same narrowing on the minima, while they are wide; only the set of groups matters
    gi = smallest_k(mins, k, group, sorted=False)[1]
    cols = _group_columns(gi, ng, group)
    v, j = torch.topk(d.gather(1, cols), k, dim=1, largest=False, sorted=sorted)
    return v, cols.gather(1, j)


def _narrows(width: int, k: int, group: int) -> bool:
    """Whether rows of ``width`` are worth narrowing to their k best column groups first."""
    return width % group == 0 and width >= 4 * k * group


def _group_columns(gi: torch.Tensor, ng: int, group: int) -> torch.Tensor:
    """(R, k) group ids -> (R, k * group) their columns (group j: j, j + ng, j + 2 ng, ...)."""
    return (gi[:, :, None] + torch.arange(group, device=gi.device) * ng).flatten(1)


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


def _drop_self(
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


def finalize(d2: torch.Tensor, idx: torch.Tensor) -> KNNResult:
    """(Q, k) exact squared distances and ids -> KNNResult, nearest first (ties in the
    given order)."""
    d, order = torch.sort(d2.sqrt(), dim=1, stable=True)
    return KNNResult(d, idx.gather(1, order))
