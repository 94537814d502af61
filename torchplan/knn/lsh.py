"""k-nearest neighbours by locality-sensitive hashing, after Pan, Lauterbach & Manocha (ICRA 2010).

An :class:`LSHIndex` hashes the points into L tables (``_table``: p-stable and sign hashes, sort
segmentation into buckets, a cuckoo table of key -> bucket). A search takes the queries in tiles
of queries consecutive in a table's order; each tile scans the union of its members' probed
cells (``_probes``: multi-probe LSH, Lv et al., VLDB 2007), in windows of at most
``bucket_budget`` points, so an overfull bucket costs a bounded amount and its scanned part is
the part nearest the query. A tile's distances are one matrix product, ranked in float or, for
wide tiles on CPUs with bfloat16 dot products, in bfloat16 (``_bf16``), and the best columns are
measured exactly (``_select``). The per-table top k are merged across tables with duplicates
removed, and all-kNN lists then take in the points that list them (reverse neighbours). Where
parameters are left to None they follow the data's scale and intrinsic dimension
(``_defaults``), and the number of probes and tables follows a recall estimate made at build
time.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import NamedTuple

import torch

from torchplan.errors import InputError, check_positive_int
from torchplan.knn._bf16 import bf16_native, bf16_points, bf16_precise, wide_bf16
from torchplan.knn._defaults import (
    PROBE_STEPS,
    default_num_hashes,
    default_tiling,
    default_width_factor,
    estimate_scale,
    exact_knn,
)
from torchplan.knn._density import density_classes
from torchplan.knn._frame import Frame
from torchplan.knn._probes import table_order, tile_probes
from torchplan.knn._select import (
    BATCH_BYTES,
    BLOCK_BYTES,
    GROUP,
    add_reverse,
    drop_self,
    merge,
    narrows,
    pad64,
    plan_batches,
    tile_float,
)
from torchplan.knn._table import BuildStats, Table, build_table, expand_windows
from torchplan.knn._tune import auto_config
from torchplan.knn.brute import (
    KNNResult,
    check_points,
    check_queries,
    check_result_size,
    check_weights,
    empty_result,
    pad_result,
)

__all__ = ["LSHConfig", "LSHIndex", "RecallSample"]

# A tile whose distance block exceeds _SLICE_ABOVE (the wide tiles of high-dimensional data)
# is computed in row slices, each reduced while in cache (``tile_float``).
_SLICE_ABOVE = 8 << 20


@dataclass(frozen=True)
class LSHConfig:
    """Parameters of an :class:`LSHIndex`. The defaults aim at recall@15 >= 0.95 on planning data.

    Attributes:
        num_tables: L, the number of hash tables (>= 1). None starts from 1 (2 where the cells
            have fewer neighbours, 3**M - 1, than the probe count: low dimensions) and adds
            tables, up to ``max_tables``, until the recall@``k_hint`` estimated at build time
            reaches ``target_recall``.
        target_recall: the recall@``k_hint`` in (0, 1] that ``num_tables=None`` builds for,
            estimated on about ``recall_sample`` indexed points (runs of neighbours in the
            first table's order, searched as all-kNN tiles are) against brute force, ties
            counted as found (see ``LSHIndex.estimate_recall``). Default 0.95.
        max_tables: most tables ``num_tables=None`` builds (>= 1; default 8).
        recall_sample: points of the recall estimate (>= 1; at least two runs of
            ``tile_size``, fewer when N is smaller).
        num_hashes: M, p-stable hashes per table (>= 1); None picks ``default_num_hashes`` of
            the data's intrinsic dimension (estimated at build time).
        bucket_width: W in weighted units (> 0); None sets ``width_factor`` times the median
            distance to the ``k_hint``-th neighbour, estimated from a sample at build time.
        width_factor: W / (k-th neighbour distance) (> 0) when ``bucket_width`` is None; None:
            ``default_width_factor`` of the intrinsic dimension and M.
        num_probes: extra buckets probed per table (multi-probe LSH; >= 0, 0 is the paper's
            scheme). None: 64 where ``num_tables`` is given; with ``num_tables=None`` the first
            of 32, 40, 48 and 64 whose estimated recall reaches ``target_recall``, before any
            table is added.
        query_probes: probes for ``query()`` (>= 0; points that are not indexed share fewer
            probes with their tile mates); None is twice ``num_probes``. A search without
            probes scans each query's own bucket only, as in the paper.
        bucket_budget: C, at most this many points scanned in each probed bucket per query
            (>= 1). None: 128, or 256 from intrinsic dimension 7 up (see ``tile_size``).
        tile_size: queries that share one scan (>= 1): a tile of this many queries,
            consecutive in a table's order, scans the union of their probed windows (1: each
            query alone). None: 96, or 384 from intrinsic dimension 7 up, where neighbours
            spread over many cells and a large tile's wider union finds them with fewer tables.
        slab_margin: with one p-stable hash fewer than Euclidean columns (the default in 7-D and
            8-D) a cell is a prism, unbounded along one axis; a tile then scans only the
            part of each probed cell within this many k-th-neighbour distances (>= 0; the
            build's estimate, see ``bucket_width``) of its members along that axis. Default
            0.7; None scans whole cells.
        spherical: column ranges ``(lo, hi)`` of the points that hold unit vectors (spherical
            joints); they are hashed by sign random projections (Sec. IV-D), not p-stable ones.
        sign_hashes: sign projections per spherical range (>= 1).
        orthogonal: a table's p-stable directions mutually orthogonal, each of the Gaussian's
            mean squared length (fewer bad tables: see ``hashing.orthogonal_directions``); False
            draws them Gaussian, as the paper does and ``paper()`` does. Orthogonal cells are
            smaller at equal W, so with a fixed L and no probes they find less.
        bf16_scan: rank the columns of wide tiles (the union scans of high-dimensional data)
            by squared distances computed in bfloat16, then measure a few more columns than
            needed exactly (the recall estimate's exact answer stays in float, proven exact).
            None: where the points are on a CPU with bfloat16 dot products (AVX512-BF16 or
            AMX), whose bfloat16 products run several times faster than float32 ones, and
            where bfloat16's rounding of |x|^2 is under 2% of the squared k-th-neighbour
            distance. True: also elsewhere
            (GPUs included), except where tiles must be centred for float precision (data far
            from the origin relative to its neighbour distances); False: never.
        density_classes: per-region bucket widths where the data's density varies: every
            point (and query) takes the class c of its nearest of 1,024 sampled points, from
            that point's k-th-neighbour distance (``round(log2(r / median r))``, |c| <= 3),
            and is searched in tables of width ``W * 2**c`` (``_density``); a table is then
            one per class. None: where the sampled distances spread more than 2.5x from
            their 10% to their 90% quantile; True: always (N >= 4,096); False: never.
        reverse_neighbours: ``all_knn`` also offers every point to the points it found, as a
            candidate at the distance already measured (the relation is nearly symmetric:
            where j is among i's nearest, i is likely among j's). Not in ``paper()``; the
            build's recall estimate leaves it out, so it only adds.
        k_hint: the k that sizes the default bucket width and the recall estimate (>= 1).
        seed: seed of every random choice (same seed, same device: same index and results).
        memory_budget: bytes for one chunk of per-query candidate work (>= 1).
        cuckoo_load: load factor of the cuckoo tables, in (0, 0.95].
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
    density_classes: bool | None = None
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
        return auto_config(
            cls, LSHIndex, points, k, target_recall, weights=weights, time_budget=time_budget,
            seed=seed,
        )  # fmt: skip

    def validate(self, dim: int) -> None:
        """Raise InputError for out-of-range fields (``dim`` is the point dimension)."""
        for name in ("num_tables", "num_hashes", "bucket_budget", "tile_size"):
            if getattr(self, name) is not None:
                check_positive_int(getattr(self, name), f"LSHConfig({name})")
        for name in ("max_tables", "recall_sample", "sign_hashes", "k_hint", "memory_budget"):
            check_positive_int(getattr(self, name), f"LSHConfig({name})")
        for name in ("num_probes", "query_probes"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, int) or value < 0
            ):
                raise InputError(f"LSHConfig({name}): expected an int >= 0, got {value!r}")
        _check_real(self.target_recall, "target_recall", "a number in (0, 1]", 0.0, 1.0)
        _check_real(self.cuckoo_load, "cuckoo_load", "a number in (0, 0.95]", 0.0, 0.95)
        for name in ("bucket_width", "width_factor"):
            if getattr(self, name) is not None:
                _check_real(getattr(self, name), name, "a finite number > 0", 0.0, math.inf)
        if self.slab_margin is not None:
            _check_real(self.slab_margin, "slab_margin", "None or a number >= 0", -1.0, math.inf)
            if self.slab_margin < 0:
                raise InputError(
                    f"LSHConfig(slab_margin): expected None or a number >= 0, "
                    f"got {self.slab_margin!r}"
                )
        if isinstance(self.cuckoo_subtables, bool) or not isinstance(self.cuckoo_subtables, int):
            raise InputError(
                f"LSHConfig(cuckoo_subtables): expected an int, got {self.cuckoo_subtables!r}"
            )
        if not 3 <= self.cuckoo_subtables <= 64:
            raise InputError(
                f"LSHConfig(cuckoo_subtables): expected an int in [3, 64], "
                f"got {self.cuckoo_subtables}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise InputError(f"LSHConfig(seed): expected an int, got {self.seed!r}")
        if not -(2**62) <= self.seed < 2**62:
            raise InputError(
                f"LSHConfig(seed): expected an int in [-2**62, 2**62), got {self.seed}"
            )
        for name in ("bf16_scan", "density_classes"):
            if getattr(self, name) is not None and not isinstance(getattr(self, name), bool):
                raise InputError(
                    f"LSHConfig({name}): expected None or a bool, got {getattr(self, name)!r}"
                )
        for name in ("reverse_neighbours", "orthogonal"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"LSHConfig({name}): expected a bool, got {getattr(self, name)!r}")
        _check_spherical(self.spherical, dim)


def _check_real(value: object, name: str, expected: str, low: float, high: float) -> None:
    """InputError naming ``LSHConfig(name)`` unless ``value`` is a real number in (low, high]."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not (ok and math.isfinite(value) and low < value <= high):
        raise InputError(f"LSHConfig({name}): expected {expected}, got {value!r}")


def _check_spherical(spherical: object, dim: int) -> None:
    """InputError unless ``spherical`` is a tuple of disjoint (lo, hi) column ranges."""
    if not isinstance(spherical, (tuple, list)):
        raise InputError(f"LSHConfig(spherical): expected a tuple of (lo, hi), got {spherical!r}")
    covered: set[int] = set()
    for rng in spherical:
        ints = isinstance(rng, (tuple, list)) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in rng
        )
        if not ints or len(rng) != 2 or not (0 <= rng[0] < rng[1] <= dim):
            raise InputError(
                f"LSHConfig(spherical): expected column ranges (lo, hi) with "
                f"0 <= lo < hi <= {dim}, got {rng!r}"
            )
        span = set(range(rng[0], rng[1]))
        if span & covered:
            raise InputError(f"LSHConfig(spherical): ranges overlap: {spherical}")
        covered |= span


class RecallSample(NamedTuple):
    """The points of an index's recall estimate and their exact answer.

    Attributes:
        ids: (S,) int64 ids of the indexed points searched.
        kth: (S,) their exact distances to their k-th nearest other indexed point.
        k: the k of the estimate (``k_hint``, at most N - 1).
    """

    ids: torch.Tensor
    kth: torch.Tensor
    k: int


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
        # The Euclidean columns centred on their median and every column scaled by a power of
        # two (``_frame``): distances in matrix-product form then lose little precision, and
        # data of any unit or with outliers is handled alike (unit vectors stay uncentred).
        euclid = torch.ones(points.shape[1], dtype=torch.bool)
        for lo, hi in config.spherical:
            euclid[lo:hi] = False
        self._frame, self._x = Frame.fit(x, "LSHIndex(points)", centred=euclid, seed=config.seed)
        knn_distance, self.intrinsic_dim, spread = estimate_scale(
            self._x, config.k_hint, seed=config.seed, with_sample=True
        )
        self._classes = None  # per-region widths where the density varies (``_density``)
        if config.density_classes is not False:
            self._classes = density_classes(
                self._x, config.k_hint, spread, seed=config.seed, force=bool(config.density_classes)
            )
        self._point_class = None if self._classes is None else self._classes.of(self._x)
        euclid_dims = int(euclid.sum())
        self.num_hashes = config.num_hashes or default_num_hashes(
            max(1, min(euclid_dims, round(self.intrinsic_dim)))
        )
        factor = config.width_factor or default_width_factor(self.intrinsic_dim, self.num_hashes)
        # W in the frame's units; ``bucket_width`` in the (weighted) units of the points
        self._width = (
            config.bucket_width * self._frame.scale
            if config.bucket_width
            else factor * knn_distance
        )
        self.bucket_width = self._width / self._frame.scale
        self._width_source = "LSHIndex(points)"  # what set W, for errors that it is too small
        if config.bucket_width or config.width_factor:
            field = "bucket_width" if config.bucket_width else "width_factor"
            self._width_source = f"LSHConfig({field})"
        tile, budget = default_tiling(self.intrinsic_dim)
        self.tile_size = config.tile_size or tile
        self.bucket_budget = config.bucket_budget or budget
        # Centre every tile too when float rounding of |x|^2 could rival neighbour distances.
        extent = float(self._x.abs().amax()) if self._x.numel() else 0.0
        eps = torch.finfo(points.dtype).eps
        self._centre_tiles = eps * (2 * extent) ** 2 > 1e-4 * max(knn_distance, 1e-30) ** 2
        self._reach = None if config.slab_margin is None else config.slab_margin * knn_distance
        self._bf16_precise = bf16_precise(self._x, knn_distance)
        self._bf16 = self._bf16_wanted(points.device)
        self.stats = BuildStats()
        gen = torch.Generator().manual_seed(config.seed)
        num_tables = config.num_tables
        self.estimated_recall: float | None = None
        self._recall_sample: RecallSample | None = None
        adaptive = config.num_probes is None and num_tables is None and len(self) > 1
        self.num_probes = PROBE_STEPS[-1] if config.num_probes is None else config.num_probes
        if num_tables is None:
            neighbours = 3 ** min(self.num_hashes, 20) - 1
            num_tables = min(2 if neighbours < self.num_probes else 1, config.max_tables)
        self.tables: list[Table] = []
        for _ in range(num_tables):
            self._add_table(gen)
        if config.num_tables is None and len(self) > 1:
            for probes in PROBE_STEPS if adaptive else (self.num_probes,):
                self.num_probes = probes  # fewer probes first: one host sync per step
                self.estimated_recall = self.estimate_recall()
                if self.estimated_recall >= config.target_recall:
                    break
            while self.estimated_recall < config.target_recall and (
                len(self.tables) < config.max_tables
            ):  # one host sync per added table (a build-time decision)
                self._add_table(gen)
                self.estimated_recall = self.estimate_recall()

    def _bf16_wanted(self, device: torch.device) -> bool:
        """Whether wide tiles are ranked in bfloat16 on ``device`` (``LSHConfig.bf16_scan``)."""
        if self._centre_tiles:  # float precision needs tiles centred: no bfloat16
            return False
        if self.config.bf16_scan is not None:
            return self.config.bf16_scan
        return bf16_native(device) and self._bf16_precise

    def _add_table(self, gen: torch.Generator) -> None:
        """Build one more table (with density classes, one per class), its hashes drawn from
        ``gen``."""
        if self._classes is None:
            self._add_one(gen, None)
        else:
            for c in self._classes.present:
                self._add_one(gen, c)

    def _add_one(self, gen: torch.Generator, route: int | None) -> None:
        cfg = self.config
        scale = 1.0 if route is None else 2.0**route
        t = build_table(
            self._x,
            gen,
            num_hashes=self.num_hashes,
            bucket_width=self._width * scale,
            spherical=cfg.spherical,
            sign_hashes=cfg.sign_hashes,
            orthogonal=cfg.orthogonal,
            prisms=self._reach is not None,
            cuckoo_subtables=cfg.cuckoo_subtables,
            cuckoo_load=cfg.cuckoo_load,
            cuckoo_seed=cfg.seed + len(self.stats.buckets),
            width_name=self._width_source,
        )
        t.route, t.width_scale = route, scale
        self.stats.add(t)
        self.tables.append(t)

    # ------------------------------------------------------------------ recall estimate
    def recall_sample(self) -> RecallSample:
        """The points of the recall estimate and their exact k-th neighbour distances.

        About ``recall_sample`` indexed points in runs of ``tile_size`` consecutive in the first
        table's tile order, so that they share scans as the tiles of an all-kNN pass do; the
        runs are evenly spaced from a random offset (seeded by ``seed``): the order is a
        space-filling one, so they spread over the data, and there are at least two, tiles
        differing. Drawn and answered by brute force once per index (a few host syncs).
        """
        if len(self) < 2:
            raise InputError(
                f"LSHIndex.recall_sample: needs at least 2 indexed points, got {len(self)}"
            )
        if self._recall_sample is None:
            cfg, n = self.config, len(self)
            k = min(cfg.k_hint, n - 1)
            tile = self.tile_size
            runs = max(2, round(min(cfg.recall_sample, n) / tile))
            gen = torch.Generator().manual_seed(cfg.seed + 104729)
            span = max(1, n - tile + 1)
            offset = float(torch.rand((), generator=gen))
            first = ((torch.arange(runs) + offset) * (span / runs)).long().clamp(max=span - 1)
            pos = (first[:, None] + torch.arange(min(tile, n))[None, :]).reshape(-1)
            t0 = self.tables[0]
            order = t0.perm if t0.tile_order is None else t0.tile_order
            ids = order[torch.unique(pos).to(self.device)]
            kth = exact_knn(self._x, self._x[ids], k, ids)[:, -1] / self._frame.scale
            self._recall_sample = RecallSample(ids, kth, k)
        return self._recall_sample

    def estimate_recall(self, sample: RecallSample | None = None) -> float:
        """Recall@``k_hint`` of the sample's points searched as ``all_knn`` searches them
        (``num_probes`` probes, every table, no reverse neighbours), ties counted as found.

        Args:
            sample: the ``recall_sample()`` of an index over the same points and weights with
                the same ``k_hint`` (one with more tables, say), whose exact answer is then
                reused; None: this index's own.
        Returns:
            The fraction of the sample's k nearest neighbours found, in [0, 1] (a host sync).
        """
        if len(self) < 2:
            raise InputError(
                f"LSHIndex.estimate_recall: needs at least 2 indexed points, got {len(self)}"
            )
        if sample is None:
            sample = self.recall_sample()
        elif not isinstance(sample, RecallSample):
            raise InputError(
                f"LSHIndex.estimate_recall(sample): expected a RecallSample or None, "
                f"got {type(sample).__name__}"
            )
        k = min(self.config.k_hint, len(self) - 1)
        if sample.k != k:
            raise InputError(
                f"LSHIndex.estimate_recall(sample): expected a sample of k={k} over these "
                f"{len(self)} points, got k={sample.k}"
            )
        ids, kth = sample.ids, sample.kth
        if ids.device != self.device or kth.shape != ids.shape:
            raise InputError(
                f"LSHIndex.estimate_recall(sample): expected ids and kth of one shape on "
                f"{self.device}, got {tuple(ids.shape)} on {ids.device} and {tuple(kth.shape)}"
            )
        qx = self._x[ids]
        qc = None if self._point_class is None else self._point_class[ids]
        *_, (d, found) = self._search_tables(qx, k + 1, False, self.num_probes, qc)
        found = torch.where(found == ids[:, None], -1, found)  # the query itself does not count
        d = torch.where(found >= 0, d, float("inf")).sqrt_()
        bound = kth[:, None] * (self._frame.scale * (1 + 1e-5)) + 1e-12
        hits = ((found >= 0) & (d <= bound)).sum(1).clamp(max=k)
        return float(hits.sum()) / (k * ids.numel())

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
        other._frame = self._frame.to(device)
        other._classes = None if self._classes is None else self._classes.to(device)
        other._point_class = None if self._point_class is None else self._point_class.to(device)
        other._x = self._x.to(device)
        other._centre_tiles = self._centre_tiles
        other._reach = self._reach
        other._bf16_precise = self._bf16_precise
        other._bf16 = other._bf16_wanted(torch.device(device))
        other.num_hashes = self.num_hashes
        other.num_probes = self.num_probes
        other.tile_size = self.tile_size
        other.bucket_budget = self.bucket_budget
        other.intrinsic_dim = self.intrinsic_dim
        other.bucket_width = self.bucket_width
        other._width = self._width
        other._width_source = self._width_source
        other.estimated_recall = self.estimated_recall
        other._recall_sample = None
        other.stats = self.stats
        other.tables = [t.to(device) for t in self.tables]
        return other

    def query(self, queries: torch.Tensor, k: int) -> KNNResult:
        """Approximate k nearest indexed points of each query.

        Args:
            queries: (Q, D) on the index's device, same dtype as the points, within the
                points' range (see ``_frame``: squared distances must not overflow).
            k: neighbours per query (>= 1; rows are padded beyond what was found, and beyond
                N in any case).
        Returns:
            KNNResult with (Q, k) dists and idx, nearest first.
        """
        queries = check_queries(queries, "LSHIndex.query(queries)", self.points, finite=False)
        k = check_positive_int(k, "LSHIndex.query(k)")
        check_result_size(queries.shape[0], k, self.points, "LSHIndex.query(k)")
        qx = queries if self.weights is None else queries * self.weights
        qx = self._frame.apply(qx, "LSHIndex.query(queries)")
        cfg = self.config
        probes = 2 * self.num_probes if cfg.query_probes is None else cfg.query_probes
        if qx.shape[0] == 0:
            return empty_result(0, k, self.points)
        qc = None if self._classes is None else self._classes.of(qx)
        *_, (d2, idx) = self._search_tables(qx, min(k, len(self)), False, probes, qc)
        return pad_result(self._finalize(d2, idx), k)

    def all_knn(self, k: int) -> KNNResult:
        """Approximate k nearest neighbours of every indexed point, the point itself excluded.

        Args:
            k: neighbours per point (>= 1); columns beyond the N - 1 other points are padded.
        Returns:
            KNNResult with (N, k) dists and idx.
        """
        k = check_positive_int(k, "LSHIndex.all_knn(k)")
        check_result_size(len(self), k, self.points, "LSHIndex.all_knn(k)")
        kk = min(k, len(self) - 1)
        if kk == 0:  # a single point has no neighbours
            return empty_result(len(self), k, self.points)
        *_, (d2, idx) = self._search_tables(self._x, kk, True, self.num_probes, self._point_class)
        if self.config.reverse_neighbours:
            d2, idx = add_reverse(d2, idx)
        return pad_result(self._finalize(d2, idx), k)

    def all_knn_by_tables(self, k: int) -> Iterator[KNNResult]:
        """``all_knn(k)`` after 1, 2, ..., L tables: how quality grows with L (the paper's
        Fig. 4) at the cost of one all-kNN pass."""
        k = check_positive_int(k, "LSHIndex.all_knn_by_tables(k)")
        check_result_size(len(self), k, self.points, "LSHIndex.all_knn_by_tables(k)")
        kk = min(k, len(self) - 1)
        if kk == 0:  # a single point has no neighbours
            yield empty_result(len(self), k, self.points)
            return
        for d2, idx in self._search_tables(self._x, kk, True, self.num_probes, self._point_class):
            if self.config.reverse_neighbours:
                d2, idx = add_reverse(d2, idx)
            yield pad_result(self._finalize(d2, idx), k)

    def chunk_size(self, k: int, probes: int | None = None) -> int:
        """Queries searched together in one chunk of ``config.memory_budget`` bytes (a
        multiple of ``tile_size``), for k neighbours and ``probes`` probes per table (None:
        ``num_probes``, as ``all_knn`` searches). The host syncs of a search are a fixed
        number per chunk and table, plus a fixed number per call."""
        k = check_positive_int(k, "LSHIndex.chunk_size(k)")
        probes = self.num_probes if probes is None else probes
        pstable = any(t.hash.num_pstable for t in self.tables)
        return self._chunk_queries(k, 1 + (probes if pstable else 0))

    # ------------------------------------------------------------------ search
    def _chunk_queries(self, k: int, p1: int) -> int:
        """Queries per chunk: their probes' windows (``p1`` per table) and their k best rows
        of exact measures fit the memory budget."""
        per_member = max(p1 * 160, 16 * (k + 1) * (self._x.shape[1] + 4))
        tile = self.tile_size
        return max(tile, (self.config.memory_budget // per_member) // tile * tile)

    def _finalize(self, d2: torch.Tensor, idx: torch.Tensor) -> KNNResult:
        """(Q, k) exact squared distances in the frame and ids -> KNNResult in the points'
        units and dtype, nearest first (ties in the given order)."""
        d, order = torch.sort(d2, dim=1, stable=True)
        d = (d.sqrt_() / self._frame.scale).to(self.points.dtype)
        return KNNResult(d, idx.gather(1, order))

    def _search_tables(
        self,
        qx: torch.Tensor,
        k: int,
        exclude_self: bool,
        probes: int,
        qclass: torch.Tensor | None = None,
    ):
        """Yield the (Q, k) exact squared distances and ids found after each table in turn
        (``all_knn_by_tables`` reads prefixes); ``qclass`` (Q,): the queries' density classes,
        each searched in the tables of its class only."""
        best_d = best_i = None
        for table in self.tables:
            d, i = self._search_table(table, qx, k, exclude_self, probes, qclass)
            best_d, best_i = (d, i) if best_d is None else merge(best_d, best_i, d, i, k)
            yield best_d, best_i

    def _search_table(
        self,
        t: Table,
        qx: torch.Tensor,
        k: int,
        exclude_self: bool,
        probes: int,
        qclass: torch.Tensor | None = None,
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
            order = table_order(t, qx)
        if t.route is not None and qclass is not None:  # only the queries of its class
            order = order[qclass[order] == t.route]
            contiguous = False
        n_pts = t.perm.numel()
        xs = self._x[t.perm]
        # points with their squared norms, and a last row that padding slots read: norm inf
        xs = torch.cat([xs, xs.square().sum(1, keepdim=True)], 1)
        xs = torch.cat([xs, xs.new_zeros(1, xs.shape[1])])
        xs[-1, -1] = float("inf")
        xs16 = bf16_points(xs) if self._bf16 else None
        members = self._chunk_queries(k, p1)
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
            reach = None if self._reach is None else self._reach * t.width_scale
            start, length, home = tile_probes(
                t, q, rows, tile, probes, budget=self.bucket_budget, reach=reach
            )  # (NT, U), (NT, T)
            width = length.sum(1)
            by_width = torch.argsort(width)
            widths = width[by_width].tolist()  # one host sync: plan the batches of tiles
            per_col = (qx.shape[1] + tile + 3) * qx.element_size()
            # batches of tiles, a fixed number of launches each: cache-sized on CPUs (a block
            # is then selected while in cache), larger elsewhere, where launches cost more
            cpu = qx.device.type == "cpu"
            block = min(cfg.memory_budget, BLOCK_BYTES if cpu else BATCH_BYTES)
            plan = plan_batches(widths, block // per_col)
            need = max(((hi - lo) * tile * pad64(widths[hi - 1]) for lo, hi in plan), default=0)
            if work is None or work.numel() < need:
                work = qx.new_empty(need)
            for lo, hi in plan:
                sel = by_width[lo:hi]
                colpos = expand_windows(start[sel], length[sel], pad64(widths[hi - 1]), n_pts)
                d, i = self._tile_topk(
                    t, xs, xs16, q.view(nt, tile, -1)[sel], rows.view(nt, tile)[sel],
                    None if home is None else home[sel], colpos, k, exclude_self, work,
                )  # fmt: skip
                rw = rows.view(nt, tile)[sel].reshape(-1)
                rw = torch.where(rw >= 0, rw, q_count)
                out_d[rw] = d
                out_i[rw] = i
        return out_d[:q_count], out_i[:q_count]

    def _tile_topk(
        self,
        t: Table,
        xs: torch.Tensor,
        xs16: torch.Tensor | None,
        q: torch.Tensor,
        rows: torch.Tensor,
        home: torch.Tensor | None,
        colpos: torch.Tensor,
        k: int,
        exclude_self: bool,
        work: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per member of each tile, the k nearest of the tile's columns.

        ``xs`` (N + 1, D + 1) holds the (shifted, weighted) points in the table's sorted order,
        with their squared norms as a last column, then a padding row of norm inf; ``xs16`` is
        its bfloat16 form where wide tiles are ranked in bfloat16 (else None).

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
        # pass) while in cache; the best groups' columns are then measured exactly.
        wide = tile * width * work.element_size() > _SLICE_ABOVE and narrows(width, kk, GROUP)
        if wide and xs16 is not None and home is None:
            pos, d = wide_bf16(xs, xs16, q, colpos, kk, work)
        else:
            pos, d = tile_float(
                xs, q, colpos, kk, work, wide=wide, centre=self._centre_tiles, home=home,
                bpos=t.bpos,
            )  # fmt: skip
        pos = pos.clamp(max=n_pts - 1)
        i = torch.where(torch.isinf(d), -1, t.perm[pos])
        if extra:
            i, d = drop_self(i, d, rows.reshape(-1), k)
        if i.shape[1] < k:
            fill = k - i.shape[1]
            d = torch.cat([d, d.new_full((d.shape[0], fill), float("inf"))], 1)
            i = torch.cat([i, i.new_full((i.shape[0], fill), -1)], 1)
        return d, i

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
