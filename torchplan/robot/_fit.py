"""Conservative sphere fitting: cover a link's collision surface with few, tight spheres.

Guarantee. ``fit_spheres`` returns spheres such that **every point of the mesh surface** (not
only sampled points) lies within ``tolerance`` of their union. It is certified, not sampled: the
surface is cut into sub-triangles (edges <= ``spacing``, by longest-edge bisection) and each
sub-triangle T gets an upper bound on how far any of its points can lie outside the union, from
two facts:

* a sphere is convex, so if all three corners of T lie within ``r + tol`` of the centre, all of T
  does (the farthest point of T from a centre is a corner);
* every point of T is within ``rho`` (its largest corner distance) of its centroid g, so no point
  of T lies further than ``rho - (r - |g - c|)`` outside sphere (c, r).

Sub-triangles that neither test clears are split in four (a few times); any still failing
grow the sphere that needs the least growth to contain them outright. The certified bound is
reported beside the sampled maximum.

Tightness. Candidate spheres are centred inside the mesh (a grid and points stepped inward along
surface normals, "inside" by the generalised winding number) with radius ``d(c) + offset``,
``d`` the distance to the surface, so each stays within about ``offset`` of the mesh. A greedy
set cover picks as few as cover every surface sample; each is then shrunk to what it alone must
cover and redundant ones are dropped.

Meshes that are not closed. Nothing here needs a watertight mesh: the certificate is about the
surface alone, and the inside test is the winding number, which a hole only lowers near the
hole (a point deep inside a body with a few missing faces still reads near 1, so candidates are
still found; near a large hole fewer are, and the surface there is covered by small spheres
centred on it, which stays conservative). Only ``mesh_volume`` in the report loses meaning for a
mesh with large holes.

Scale. Lengths left as ``None`` take defaults for the mesh's size: a mesh whose bounding-box
diagonal is at most ``METRE_DIAGONAL`` (4) is read in metres (tolerance 1 mm, offset 30 mm,
spacing min(4 mm, longest extent / 40)); a larger one is taken to be in other units and the same
defaults are scaled by its diagonal (as if it were 1 m across: tolerance 0.1 % of the diagonal).
The lengths used are in the report. Default spacings that would exceed ``memory_budget`` are
coarsened until they fit (also in the report); explicit ones raise :class:`InputError`.

Results are cached on disk keyed by the mesh's vertices and faces and the config
(``$TORCHPLAN_CACHE`` or ``~/.cache/torchplan``); entries are checked when read.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from torchplan.errors import InputError
from torchplan.robot._fit_cover import FitLengths, fit_sphere_set
from torchplan.robot._fit_surface import (
    BYTES_PER_SUBTRIANGLE,
    certified_protrusion,
    inside,
    rows_per_block,
    subdivision_size,
    surface_subdivision,
    winding_number,
)

__all__ = [
    "METRE_DIAGONAL",
    "FitLengths",
    "SphereFit",
    "SphereFitConfig",
    "SphereReport",
    "cache_dir",
    "certified_protrusion",
    "evaluate_spheres",
    "fit_lengths",
    "fit_spheres",
    "surface_subdivision",
    "winding_number",
]

_LOG = logging.getLogger("torchplan")
_FIT_VERSION = 3
METRE_DIAGONAL = 4.0
_DEFAULT_TOLERANCE, _DEFAULT_OFFSET, _DEFAULT_SPACING = 0.001, 0.03, 0.004


def _check_length(value, name: str, allow_zero: bool = False) -> None:
    if value is None:
        return
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InputError(f"SphereFitConfig({name}): expected {bound} or None, got {value!r}")


@dataclass(frozen=True)
class SphereFitConfig:
    """Settings of :func:`fit_spheres`.

    Lengths are in the mesh's units (metres for robot links); ``None`` takes the default for
    the mesh's size (see the module docstring: metre defaults up to a 4 m bounding-box diagonal,
    scaled by the diagonal beyond).

    Attributes:
        tolerance: >= 0 or None (1 mm). Certified: every surface point lies within this
            distance of the union of spheres.
        offset: > 0 or None (30 mm). How far a sphere may reach outside the mesh
            (approximately): a candidate centred at depth d has radius d + offset. Smaller =
            tighter but more spheres.
        offset_fraction: > 0. The offset is at most this fraction of the mesh's longest extent,
            so small parts (fingers) get proportionally tight spheres.
        spacing: > 0 or None (min(4 mm, longest extent / 40), coarsened to fit
            ``memory_budget``). Longest edge of the surface sub-triangles used as samples and
            certificates.
        max_candidates: number of candidate centres for the set cover (>= 100).
        refine_steps: gradient steps that move and resize the chosen spheres to cut their
            volume outside the mesh (0 = keep the set-cover spheres).
        seed: the seed of the candidate subsampling.
        cache: read and write the disk cache.
        memory_budget: bytes (>= 1e7) the fit's work arrays may take; work runs in blocks that
            fit it, and a setting that cannot raises InputError.
    """

    tolerance: float | None = None
    offset: float | None = None
    offset_fraction: float = 0.2
    spacing: float | None = None
    max_candidates: int = 2000
    refine_steps: int = 100
    seed: int = 0
    cache: bool = True
    memory_budget: float = 2e9

    def __post_init__(self):
        _check_length(self.tolerance, "tolerance", allow_zero=True)
        _check_length(self.offset, "offset")
        _check_length(self.spacing, "spacing")
        if not (math.isfinite(self.offset_fraction) and self.offset_fraction > 0):
            raise InputError(
                f"SphereFitConfig(offset_fraction): expected > 0, got {self.offset_fraction}"
            )
        if not isinstance(self.max_candidates, int) or self.max_candidates < 100:
            raise InputError(
                f"SphereFitConfig(max_candidates): expected an int >= 100, got "
                f"{self.max_candidates!r}"
            )
        if not isinstance(self.refine_steps, int) or self.refine_steps < 0:
            raise InputError(
                f"SphereFitConfig(refine_steps): expected an int >= 0, got {self.refine_steps!r}"
            )
        budget = self.memory_budget
        if not isinstance(budget, (int, float)) or not math.isfinite(budget) or budget < 1e7:
            raise InputError(
                f"SphereFitConfig(memory_budget): expected >= 1e7 bytes, got {budget!r}"
            )


@dataclass(frozen=True)
class SphereReport:
    """How well spheres approximate a mesh (lengths in the mesh's units, volumes their cubes).

    Attributes:
        num_spheres: K.
        max_protrusion: largest distance of a surface sample outside the union (sampled).
        protrusion_bound: certified upper bound of that distance over the whole surface.
        mesh_volume: volume enclosed by the mesh (winding number; exact for closed meshes).
        union_volume: volume of the union of spheres.
        excess_volume: volume inside the union but outside the mesh.
        uncovered_volume: volume inside the mesh but outside the union.
        tolerance, offset, spacing: the lengths the fit used (NaN where not fitted, e.g.
            from :func:`evaluate_spheres`).
        unit: what the default lengths were scaled by: 1.0 for a mesh read in metres, else
            its bounding-box diagonal.
    """

    num_spheres: int
    max_protrusion: float
    protrusion_bound: float
    mesh_volume: float
    union_volume: float
    excess_volume: float
    uncovered_volume: float
    tolerance: float = math.nan
    offset: float = math.nan
    spacing: float = math.nan
    unit: float = 1.0

    @property
    def excess_ratio(self) -> float:
        """excess_volume / mesh_volume."""
        return self.excess_volume / self.mesh_volume if self.mesh_volume > 0 else math.inf


class SphereFit(NamedTuple):
    """Result of :func:`fit_spheres`: ``spheres`` (K, 4) float64 (x, y, z, r), and a report."""

    spheres: np.ndarray
    report: SphereReport


def cache_dir() -> Path:
    """Where fitted spheres are cached: ``$TORCHPLAN_CACHE`` or ``~/.cache/torchplan``."""
    root = os.environ.get("TORCHPLAN_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "torchplan"


# --------------------------------------------------------------------------- scale and budget
def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    if isinstance(mesh, (str, os.PathLike)):
        mesh = trimesh.load(mesh, force="mesh")
    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError(f"fit_spheres(mesh): expected a trimesh.Trimesh, got {type(mesh)}")
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int64)
    if len(F) == 0 or not np.isfinite(V).all():
        raise InputError("fit_spheres(mesh): the mesh has no faces or non-finite vertices")
    return V, F


def mesh_unit(V: np.ndarray) -> float:
    """1.0 for a mesh read in metres (bounding-box diagonal <= ``METRE_DIAGONAL``), else its
    diagonal: the factor the default lengths are scaled by."""
    diagonal = float(np.linalg.norm(np.ptp(V, axis=0)))
    return 1.0 if diagonal <= METRE_DIAGONAL else diagonal


def _subtriangle_limit(budget: float) -> int:
    return max(1000, int(budget // BYTES_PER_SUBTRIANGLE))


def _default_spacing(V: np.ndarray, unit: float) -> float:
    return float(min(_DEFAULT_SPACING * unit, max(float(np.ptp(V, axis=0).max()), 1e-6) / 40))


def _fitting_spacing(V, F, spacing: float, explicit: bool, budget: float, what: str) -> float:
    """``spacing`` if its subdivision fits the budget; a default one is coarsened until it
    does, an explicit one raises InputError with the numbers."""
    limit = _subtriangle_limit(budget)
    for _ in range(40):
        _, count = subdivision_size(V, F, spacing)
        if count <= limit:
            return spacing
        # sub-triangles grow as spacing^-2 over the area (as spacing^-1 on slivers)
        suggestion = spacing * math.sqrt(count / limit) * 1.05
        if explicit:
            raise InputError(
                f"{what}: SphereFitConfig(spacing={spacing:g}) cuts the surface into "
                f"{count:,} sub-triangles, about {count * BYTES_PER_SUBTRIANGLE / 1e9:.3g} GB, "
                f"over memory_budget={budget / 1e9:.3g} GB ({limit:,} sub-triangles); use "
                f"spacing >= {suggestion:.3g} or a larger memory_budget"
            )
        spacing = suggestion
    raise AssertionError("no spacing fits the memory budget")  # pragma: no cover


def fit_lengths(mesh, config: SphereFitConfig | None = None, what: str = "fit_lengths"):
    """The :class:`FitLengths` (tolerance, offset, spacing, unit) a fit of ``mesh`` with
    ``config`` uses: the given lengths, and defaults for the mesh's size for those left None."""
    V, F = _mesh_arrays(mesh)
    return _lengths(V, F, config or SphereFitConfig(), what)


def _lengths(V, F, config: SphereFitConfig, what: str) -> FitLengths:
    unit = mesh_unit(V)
    explicit = config.spacing is not None
    spacing = float(config.spacing) if explicit else _default_spacing(V, unit)
    spacing = _fitting_spacing(V, F, spacing, explicit, config.memory_budget, what)
    tolerance = _DEFAULT_TOLERANCE * unit if config.tolerance is None else config.tolerance
    offset = _DEFAULT_OFFSET * unit if config.offset is None else config.offset
    return FitLengths(float(tolerance), float(offset), float(spacing), unit)


# --------------------------------------------------------------------------- evaluation
def _union_volume_samples(
    spheres: np.ndarray, V: np.ndarray, F: np.ndarray, num: int, seed: int, budget: float
) -> tuple[float, float, float, float]:
    """(mesh volume, union volume, excess, uncovered) by stratified sampling of the bounding box
    of mesh and spheres (jittered grid of ``num`` points; winding number for the mesh)."""
    lo = np.minimum(V.min(0), (spheres[:, :3] - spheres[:, 3:]).min(0))
    hi = np.maximum(V.max(0), (spheres[:, :3] + spheres[:, 3:]).max(0))
    ext = hi - lo
    cell = (np.prod(ext) / num) ** (1 / 3)
    n = np.maximum(1, np.ceil(ext / cell).astype(int))
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1).reshape(-1, 3)
    pts = lo + (grid + rng.random(grid.shape)) * (ext / n)
    cell_volume = np.prod(ext / n)
    in_union = np.zeros(len(pts), dtype=bool)
    block = rows_per_block(40.0 * len(pts), budget)
    for s in range(0, len(spheres), block):
        sp = spheres[s : s + block]
        d = np.linalg.norm(pts[:, None, :] - sp[None, :, :3], axis=-1) <= sp[None, :, 3]
        in_union |= d.any(1)
    # points far outside every sphere and outside the mesh's box are outside the mesh
    in_box = np.all((pts >= V.min(0)) & (pts <= V.max(0)), axis=1)
    in_mesh = np.zeros(len(pts), dtype=bool)
    in_mesh[in_box] = inside(pts[in_box], V, F, budget)
    mesh_volume = in_mesh.sum() * cell_volume
    return (
        float(mesh_volume),
        float(in_union.sum() * cell_volume),
        float((in_union & ~in_mesh).sum() * cell_volume),
        float((in_mesh & ~in_union).sum() * cell_volume),
    )


def evaluate_spheres(
    mesh,
    spheres,
    *,
    spacing: float | None = None,
    volume_samples: int = 50_000,
    seed: int = 0,
    memory_budget: float = 2e9,
) -> SphereReport:
    """Measure spheres (K, 4) against a mesh: protrusion (sampled and certified) and volumes.

    ``spacing`` is the sub-triangle edge of the surface samples and certificates (None: as the
    fitter chooses for this mesh); volumes come from ``volume_samples`` stratified points (0:
    skip them, NaN).
    """
    V, F = _mesh_arrays(mesh)
    spheres = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
    config = SphereFitConfig(spacing=spacing, cache=False, memory_budget=memory_budget)
    lengths = _lengths(V, F, config, "evaluate_spheres")
    with _one_thread():
        report = _evaluate(V, F, spheres, lengths, volume_samples, seed, memory_budget)
    return _with_lengths(report, lengths, fitted=False)


def _with_lengths(report: SphereReport, lengths: FitLengths, fitted: bool) -> SphereReport:
    values = asdict(report)
    values.update(spacing=lengths.spacing, unit=lengths.unit)
    if fitted:
        values.update(tolerance=lengths.tolerance, offset=lengths.offset)
    return SphereReport(**values)


def _evaluate(V, F, spheres, lengths, volume_samples, seed, budget) -> SphereReport:
    h = lengths.spacing
    P, T, _ = surface_subdivision(V, F, h)
    samples = np.concatenate([P, V])
    if len(spheres) == 0:
        far = float("inf")
        vol = math.nan
        if volume_samples > 0:
            vol = _union_volume_samples(np.zeros((1, 4)), V, F, volume_samples, seed, budget)[0]
        return SphereReport(0, far, far, vol, 0.0, 0.0, vol)
    gap = np.full(len(samples), np.inf)
    block = rows_per_block(40.0 * len(spheres), budget)
    for s in range(0, len(samples), block):
        x = samples[s : s + block]
        d = np.linalg.norm(x[:, None, :] - spheres[None, :, :3], axis=-1) - spheres[None, :, 3]
        gap[s : s + block] = d.min(1)
    sampled = float(max(0.0, gap.max()))
    # only sub-triangles that might protrude beyond the sampled maximum need splitting
    bound = certified_protrusion(P[T], spheres, levels=5, tol=sampled + 1e-3 * h, budget=budget)
    if volume_samples > 0:
        vol = _union_volume_samples(spheres, V, F, volume_samples, seed, budget)
    else:
        vol = (math.nan,) * 4
    return SphereReport(len(spheres), sampled, max(bound, sampled), *vol)


# --------------------------------------------------------------------------- fitting and cache
@contextmanager
def _one_thread():
    """Run torch single-threaded: the fitter's tensors are small, and on a shared cpu the
    thread pool's synchronisation costs far more than it saves (restored afterwards)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _cache_key(V: np.ndarray, F: np.ndarray, config: SphereFitConfig) -> str:
    h = hashlib.sha256()
    h.update(f"torchplan-spheres-v{_FIT_VERSION}".encode())
    h.update(np.ascontiguousarray(V, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(F, dtype=np.int64).tobytes())
    values = {k: v for k, v in asdict(config).items() if k not in ("cache", "memory_budget")}
    h.update(json.dumps(values, sort_keys=True).encode())
    return h.hexdigest()[:32]


def _cache_fault(spheres: np.ndarray, report: SphereReport, V: np.ndarray, lengths: FitLengths):
    """Why a cache entry cannot be what the fitter wrote for this mesh, or None."""
    numbers = [getattr(report, f.name) for f in fields(SphereReport)]
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in numbers):
        return "its report holds non-numbers or non-finite values"
    if len(spheres) == 0 or report.num_spheres != len(spheres):
        return f"it holds {len(spheres)} spheres where its report says {report.num_spheres}"
    if not np.isfinite(spheres).all():
        return "a sphere is not finite"
    c, r = spheres[:, :3], spheres[:, 3]
    if (r <= 0).any():
        return "a radius is <= 0"
    lo, hi = V.min(0), V.max(0)
    if ((c < lo - r[:, None]) | (c > hi + r[:, None])).any():
        return "a sphere lies outside the mesh's bounding box grown by its radius"
    if r.max() > float(np.linalg.norm(hi - lo)) + 2 * lengths.offset:
        return "a radius exceeds the mesh's diagonal plus twice the offset"
    if report.tolerance != lengths.tolerance or report.spacing != lengths.spacing:
        return "its tolerance or spacing is not this fit's"
    if report.protrusion_bound > lengths.tolerance + 1e-9 * max(1.0, lengths.unit):
        return "its certified bound exceeds the tolerance"
    return None


def _read_cache(path: Path, V, lengths: FitLengths) -> SphereFit | None:
    """The cached fit at ``path`` if it passes :func:`_cache_fault`, else None (logged)."""
    try:
        data = json.loads(path.read_text())
        spheres = np.asarray(data["spheres"], dtype=np.float64).reshape(-1, 4)
        report = SphereReport(**data["report"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        _LOG.warning("sphere cache entry %s is unreadable (%s); refitting", path, exc)
        return None
    fault = _cache_fault(spheres, report, V, lengths)
    if fault is not None:
        _LOG.warning("sphere cache entry %s is refused: %s; refitting", path, fault)
        return None
    return SphereFit(spheres, report)


def _write_cache(path: Path, fit: SphereFit) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps({"spheres": fit.spheres.tolist(), "report": asdict(fit.report)}))
        tmp.replace(path)
    except OSError as exc:  # an unwritable cache only costs time
        _LOG.warning("cannot write sphere cache entry %s (%s); the fit is not cached", path, exc)


def fit_spheres(mesh, config: SphereFitConfig | None = None) -> SphereFit:
    """Fit conservative spheres to a mesh (a ``trimesh.Trimesh`` or a mesh file).

    Every point of the mesh surface lies within the tolerance (``report.tolerance``) of the
    union of the returned spheres (certified; see the module docstring). Cached on disk by
    mesh content; a cache entry that fails its checks is refitted (logged).

    Returns:
        SphereFit(spheres (K, 4) float64 as (x, y, z, r) in the mesh frame, report).

    Raises:
        InputError: a bad mesh or config, or settings whose work exceeds
            ``config.memory_budget`` (the message names the setting and the numbers).
    """
    config = config or SphereFitConfig()
    if not isinstance(config, SphereFitConfig):
        raise InputError(f"fit_spheres(config): expected a SphereFitConfig, got {type(config)}")
    V, F = _mesh_arrays(mesh)
    lengths = _lengths(V, F, config, "fit_spheres")
    path = cache_dir() / "spheres" / f"{_cache_key(V, F, config)}.json"
    if config.cache and path.is_file():
        cached = _read_cache(path, V, lengths)
        if cached is not None:
            return cached
    budget = config.memory_budget
    with _one_thread():
        spheres = fit_sphere_set(V, F, lengths, config, budget)
        report = _evaluate(V, F, spheres, lengths, 50_000, config.seed, budget)
    fit = SphereFit(spheres, _with_lengths(report, lengths, fitted=True))
    if config.cache:
        _write_cache(path, fit)
    return fit
