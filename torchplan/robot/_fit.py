"""Conservative sphere fitting: cover a link's collision surface with few, tight spheres.

Guarantee. ``fit_spheres`` returns spheres such that **every point of the mesh surface** (not
only sampled points) lies within ``tolerance`` of their union. It is certified, not sampled: the
surface is cut into sub-triangles (edges <= ``spacing``) and each sub-triangle T gets an upper
bound on how far any of its points can lie outside the union, from two facts:

* a sphere is convex, so if all three corners of T lie within ``r + tol`` of the centre, all of T
  does (the farthest point of T from a centre is a corner);
* every point of T is within ``rho`` (its largest corner distance) of its centroid g, so no point
  of T lies further than ``rho - (r - |g - c|)`` outside sphere (c, r).

Sub-triangles that neither test clears are split in four (a few times); any still failing
grow the sphere that needs the least growth to contain them outright. The certified bound is
reported beside the sampled maximum.

Tightness. Candidate spheres are centred inside the mesh (a grid and points stepped inward along
surface normals, "inside" by the generalised winding number, robust to the unclosed meshes
collision models often are) with radius ``d(c) + offset``, ``d`` the distance to the surface, so
each stays within about ``offset`` of the mesh. A greedy set cover picks as few as cover every
surface sample; each is then shrunk to what it alone must cover and redundant ones are dropped.

Results are cached on disk keyed by the mesh's vertices and faces and the config
(``$TORCHPLAN_CACHE`` or ``~/.cache/torchplan``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from torchplan.errors import InputError

__all__ = [
    "SphereFit",
    "SphereFitConfig",
    "SphereReport",
    "cache_dir",
    "evaluate_spheres",
    "fit_spheres",
    "surface_subdivision",
    "winding_number",
]

_FIT_VERSION = 2


@dataclass(frozen=True)
class SphereFitConfig:
    """Settings of :func:`fit_spheres`.

    Attributes:
        tolerance: m, >= 0. Certified: every surface point lies within this distance of the
            union of spheres.
        offset: m, > 0. How far a sphere may reach outside the mesh (approximately): a candidate
            centred at depth d has radius d + offset. Smaller = tighter but more spheres.
        offset_fraction: > 0. The offset is at most this fraction of the mesh's longest extent,
            so small parts (fingers) get proportionally tight spheres.
        spacing: m, > 0, or None. Longest edge of the surface sub-triangles used as samples and
            certificates; None = min(4 mm, longest mesh extent / 40).
        max_candidates: number of candidate centres for the set cover (>= 100).
        refine_steps: gradient steps that move and resize the chosen spheres to cut their
            volume outside the mesh (0 = keep the set-cover spheres).
        seed: the seed of the candidate subsampling.
        cache: read and write the disk cache.
    """

    tolerance: float = 0.001
    offset: float = 0.03
    offset_fraction: float = 0.2
    spacing: float | None = None
    max_candidates: int = 2000
    refine_steps: int = 100
    seed: int = 0
    cache: bool = True

    def __post_init__(self):
        if not (math.isfinite(self.tolerance) and self.tolerance >= 0):
            raise InputError(f"SphereFitConfig(tolerance): expected >= 0 m, got {self.tolerance}")
        if not (math.isfinite(self.offset) and self.offset > 0):
            raise InputError(f"SphereFitConfig(offset): expected > 0 m, got {self.offset}")
        if not (math.isfinite(self.offset_fraction) and self.offset_fraction > 0):
            raise InputError(
                f"SphereFitConfig(offset_fraction): expected > 0, got {self.offset_fraction}"
            )
        if self.spacing is not None and not (math.isfinite(self.spacing) and self.spacing > 0):
            raise InputError(f"SphereFitConfig(spacing): expected > 0 m, got {self.spacing}")
        if self.max_candidates < 100:
            raise InputError(
                f"SphereFitConfig(max_candidates): expected >= 100, got {self.max_candidates}"
            )


@dataclass(frozen=True)
class SphereReport:
    """How well spheres approximate a mesh (lengths in m, volumes in m^3).

    Attributes:
        num_spheres: K.
        max_protrusion: largest distance of a surface sample outside the union (sampled).
        protrusion_bound: certified upper bound of that distance over the whole surface.
        mesh_volume: volume enclosed by the mesh (winding number; exact for closed meshes).
        union_volume: volume of the union of spheres.
        excess_volume: volume inside the union but outside the mesh.
        uncovered_volume: volume inside the mesh but outside the union.
    """

    num_spheres: int
    max_protrusion: float
    protrusion_bound: float
    mesh_volume: float
    union_volume: float
    excess_volume: float
    uncovered_volume: float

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


# --------------------------------------------------------------------------- geometry helpers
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


def _exact_winding(pts: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """Sum of the signed solid angles of triangles tri (M, 3, 3) seen from pts (N, 3), / 4 pi
    (Van Oosterom and Strackee), in (points, faces) blocks held as separate coordinate planes so
    that every operation is a flat elementwise kernel."""
    out = torch.zeros(len(pts), dtype=pts.dtype)
    if len(tri) == 0 or len(pts) == 0:
        return out
    corners = [[tri[:, k, d] for d in range(3)] for k in range(3)]  # corner k, coordinate d
    chunk = max(1, int(4e6 // len(tri)))
    for s in range(0, len(pts), chunk):
        p = pts[s : s + chunk]
        a, b, c = (
            [corners[k][d].unsqueeze(0) - p[:, d : d + 1] for d in range(3)] for k in range(3)
        )
        la = torch.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        lb = torch.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
        lc = torch.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
        det = (
            a[0] * (b[1] * c[2] - b[2] * c[1])
            + a[1] * (b[2] * c[0] - b[0] * c[2])
            + a[2] * (b[0] * c[1] - b[1] * c[0])
        )
        ab = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
        ac = a[0] * c[0] + a[1] * c[1] + a[2] * c[2]
        bc = b[0] * c[0] + b[1] * c[1] + b[2] * c[2]
        den = la * lb * lc + ab * lc + ac * lb + bc * la
        out[s : s + chunk] = torch.atan2(det, den).sum(-1) / (2 * math.pi)
    return out


def _face_clusters(centroids: np.ndarray, leaf: int) -> list[np.ndarray]:
    """Split faces into spatially compact groups of at most ``leaf`` (median cuts, kd-style)."""
    groups, done = [np.arange(len(centroids))], []
    while groups:
        g = groups.pop()
        if len(g) <= leaf:
            done.append(g)
            continue
        pts = centroids[g]
        axis = int(np.argmax(np.ptp(pts, axis=0)))
        order = np.argsort(pts[:, axis], kind="stable")
        half = len(g) // 2
        groups += [g[order[:half]], g[order[half:]]]
    return done


def winding_number(
    points: np.ndarray, V: np.ndarray, F: np.ndarray, *, leaf: int = 64, beta: float = 2.5
) -> np.ndarray:
    """Generalised winding number (N,) of points (N, 3) w.r.t. triangles V[F]: ~1 inside a
    closed, outward-oriented mesh, ~0 outside, fractional near holes.

    Large meshes use the far-field approximation of the fast winding number: faces are grouped
    into compact clusters; a cluster further than ``beta`` times its radius from a point counts
    as one dipole (its area-weighted normal), nearer ones exactly, face by face. float32: only
    the comparison with 1/2 matters.
    """
    tri = torch.as_tensor(V[F], dtype=torch.float32)  # (M, 3, 3)
    pts = torch.as_tensor(np.asarray(points), dtype=torch.float32)
    if len(F) <= 4 * leaf:
        return _exact_winding(pts, tri).numpy().astype(np.float64)
    tri64 = V[F]
    area_vec = 0.5 * np.cross(tri64[:, 1] - tri64[:, 0], tri64[:, 2] - tri64[:, 0])  # (M, 3)
    centroid = tri64.mean(axis=1)
    out = torch.zeros(len(pts), dtype=torch.float32)
    for group in _face_clusters(centroid, leaf):
        area = np.linalg.norm(area_vec[group], axis=1)
        weight = area / area.sum() if area.sum() > 0 else np.full(len(group), 1 / len(group))
        centre = (centroid[group] * weight[:, None]).sum(0)
        radius = float(np.linalg.norm(tri64[group].reshape(-1, 3) - centre, axis=1).max())
        dipole = torch.as_tensor(area_vec[group].sum(0), dtype=torch.float32)
        rel = torch.as_tensor(centre, dtype=torch.float32) - pts  # (N, 3)
        dist = rel.norm(dim=1)
        near = dist <= beta * radius
        far = ~near
        out[far] += (rel[far] @ dipole) / (4 * math.pi * dist[far] ** 3)
        if near.any():
            out[near] += _exact_winding(pts[near], tri[torch.as_tensor(group)])
    return out.numpy().astype(np.float64)


def _inside(points: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    return np.abs(winding_number(points, V, F)) > 0.5


def surface_subdivision(
    V: np.ndarray, F: np.ndarray, spacing: float, max_split: int = 200
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut every triangle into n^2 similar sub-triangles, n = ceil(longest edge / spacing).

    Returns points (P, 3), sub-triangles (T, 3) indexing them, and the face of each point (P,);
    together the sub-triangles cover the whole surface (points on shared edges are repeated).
    """
    tri = V[F]
    longest = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=-1), axis=1)  # (M,)
    n_split = np.clip(np.ceil(longest / spacing).astype(np.int64), 1, max_split)
    points, tris, owner, base = [], [], [], 0
    for n in np.unique(n_split):
        faces = np.nonzero(n_split == n)[0]
        ij = [(i, j) for i in range(n + 1) for j in range(n + 1 - i)]
        idx = {p: k for k, p in enumerate(ij)}
        w = np.array([[1 - (i + j) / n, i / n, j / n] for i, j in ij])  # (G, 3)
        sub = [(idx[i, j], idx[i + 1, j], idx[i, j + 1]) for i, j in ij if i + j < n]
        sub += [(idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]) for i, j in ij if i + j < n - 1]
        sub = np.array(sub, dtype=np.int64)  # (n^2, 3)
        pts = np.einsum("gk,fkd->fgd", w, tri[faces]).reshape(-1, 3)
        G = len(ij)
        offsets = base + G * np.arange(len(faces))
        tris.append((sub[None, :, :] + offsets[:, None, None]).reshape(-1, 3))
        points.append(pts)
        owner.append(np.repeat(faces, G))
        base += len(pts)
    return np.concatenate(points), np.concatenate(tris), np.concatenate(owner)


def _surface_distance(tree, points: np.ndarray) -> np.ndarray:
    d, _ = tree.query(points, k=1)
    return d


def _certify(
    corners: np.ndarray, centres: np.ndarray, radii: np.ndarray, tol: float, levels: int = 3
) -> tuple[np.ndarray, np.ndarray, float]:
    """Certify sub-triangles (T, 3, 3) against spheres, splitting failures ``levels`` times.

    Returns (corners of the sub-triangles still failing (F, 3, 3), for each the sphere needing
    the least growth to contain it, their bounds (F,), the largest bound among those passing).
    """
    worst = 0.0
    c = torch.as_tensor(centres)
    r = torch.as_tensor(radii)
    pending = torch.as_tensor(corners)
    for level in range(levels + 1):
        if len(pending) == 0:
            break
        bound_a = torch.empty(len(pending), dtype=torch.float64)
        best = torch.empty(len(pending), dtype=torch.int64)
        bound_b = torch.empty(len(pending), dtype=torch.float64)
        step = max(1, int(4e6 // max(1, len(c))))
        for s in range(0, len(pending), step):
            T = pending[s : s + step]  # (n, 3, 3)
            dist = (T[:, :, None, :] - c[None, None]).norm(dim=-1)  # (n, 3, K)
            need = dist.max(dim=1).values - r  # (n, K): protrusion bound for one sphere
            bound_a[s : s + step], best[s : s + step] = need.min(dim=1)
            g = T.mean(dim=1)  # (n, 3)
            rho = (T - g[:, None]).norm(dim=-1).max(dim=1).values
            depth = (r - (g[:, None] - c[None]).norm(dim=-1)).max(dim=1).values
            bound_b[s : s + step] = rho - depth
        bound = torch.minimum(bound_a, bound_b).clamp_min(0.0)
        ok = bound <= tol
        if ok.any():
            worst = max(worst, float(bound[ok].max()))
        fail = ~ok
        if level == levels or not fail.any():
            return pending[fail].numpy(), best[fail].numpy(), bound[fail].numpy(), worst
        T = pending[fail]
        m01, m12, m20 = (T[:, 0] + T[:, 1]) / 2, (T[:, 1] + T[:, 2]) / 2, (T[:, 2] + T[:, 0]) / 2
        pending = torch.cat(
            [
                torch.stack([T[:, 0], m01, m20], 1),
                torch.stack([m01, T[:, 1], m12], 1),
                torch.stack([m20, m12, T[:, 2]], 1),
                torch.stack([m01, m12, m20], 1),
            ]
        )
    return np.zeros((0, 3, 3)), np.zeros(0, dtype=np.int64), np.zeros(0), worst


def certified_protrusion(
    corners: np.ndarray, spheres: np.ndarray, levels: int = 3, tol: float = 0.0
) -> float:
    """Upper bound on the distance of any point of the sub-triangles (T, 3, 3) outside the
    union of spheres. Sub-triangles whose bound exceeds ``tol`` are split to tighten it."""
    _, _, bounds, worst = _certify(corners, spheres[:, :3], spheres[:, 3], tol, levels)
    return max(worst, float(bounds.max())) if len(bounds) else worst


def _union_volume_samples(
    spheres: np.ndarray, V: np.ndarray, F: np.ndarray, num: int, seed: int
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
    for s in range(0, len(spheres), 64):
        sp = spheres[s : s + 64]
        d = np.linalg.norm(pts[:, None, :] - sp[None, :, :3], axis=-1) <= sp[None, :, 3]
        in_union |= d.any(1)
    # points far outside every sphere and outside the mesh's box are outside the mesh
    in_box = np.all((pts >= V.min(0)) & (pts <= V.max(0)), axis=1)
    in_mesh = np.zeros(len(pts), dtype=bool)
    in_mesh[in_box] = _inside(pts[in_box], V, F)
    mesh_volume = in_mesh.sum() * cell_volume
    return (
        float(mesh_volume),
        float(in_union.sum() * cell_volume),
        float((in_union & ~in_mesh).sum() * cell_volume),
        float((in_mesh & ~in_union).sum() * cell_volume),
    )


def _default_spacing(V: np.ndarray, spacing: float | None) -> float:
    if spacing is not None:
        return float(spacing)
    return float(min(0.004, max(float(np.ptp(V, axis=0).max()), 1e-6) / 40))


def evaluate_spheres(
    mesh, spheres, *, spacing: float | None = None, volume_samples: int = 50_000, seed: int = 0
) -> SphereReport:
    """Measure spheres (K, 4) against a mesh: protrusion (sampled and certified) and volumes.

    ``spacing`` is the sub-triangle edge of the surface samples and certificates (None: as the
    fitter chooses); volumes come from ``volume_samples`` stratified points (0: skip them, NaN).
    """
    V, F = _mesh_arrays(mesh)
    spheres = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
    with _one_thread():
        return _evaluate(V, F, spheres, spacing, volume_samples, seed)


def _evaluate(V, F, spheres, spacing, volume_samples, seed) -> SphereReport:
    h = _default_spacing(V, spacing)
    P, T, _ = surface_subdivision(V, F, h)
    samples = np.concatenate([P, V])
    if len(spheres) == 0:
        far = float("inf")
        if volume_samples > 0:
            vol = _union_volume_samples(np.zeros((1, 4)), V, F, volume_samples, seed)[0]
        else:
            vol = math.nan
        return SphereReport(0, far, far, vol, 0.0, 0.0, vol)
    gap = np.full(len(samples), np.inf)
    for s in range(0, len(spheres), 64):
        sp = spheres[s : s + 64]
        d = np.linalg.norm(samples[:, None, :] - sp[None, :, :3], axis=-1) - sp[None, :, 3]
        gap = np.minimum(gap, d.min(1))
    sampled = float(max(0.0, gap.max()))
    # only sub-triangles that might protrude beyond the sampled maximum need splitting
    bound = certified_protrusion(P[T], spheres, levels=5, tol=sampled + 1e-3 * h)
    if volume_samples > 0:
        vol = _union_volume_samples(spheres, V, F, volume_samples, seed)
    else:
        vol = (math.nan,) * 4
    return SphereReport(len(spheres), sampled, max(bound, sampled), *vol)


# -------------------------------------------------------------------------------- fitting
def _candidates(V, F, P, normals, tree, spacing, config, rng):
    """Candidate centres inside the mesh and their distance to the surface."""
    lo, hi = V.min(0), V.max(0)
    ext = np.maximum(hi - lo, 1e-9)
    target = config.max_candidates
    # a grid with ~2x the budget in its box (about half is inside a typical link)
    pitch = (np.prod(ext) / (2 * target)) ** (1 / 3)
    axes = [np.arange(lo[k] + pitch / 2, hi[k], pitch) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    # points stepped inward along the normals of surface samples
    pick = rng.choice(len(P), size=min(len(P), target // 4), replace=False)
    depths = spacing * np.array([0.5, 1, 2, 4, 8, 16, 32])
    depths = depths[depths < ext.max() / 2]
    # both directions: face orientation is not trusted (unclosed meshes, flipped faces)
    steps = np.concatenate([depths, -depths])
    inward = (P[pick, None, :] - normals[pick, None, :] * steps[None, :, None]).reshape(-1, 3)
    cand = np.concatenate([grid, inward])
    cand = cand[_inside(cand, V, F)]
    if len(cand) > 2 * target:
        cand = cand[rng.choice(len(cand), size=2 * target, replace=False)]
    depth = _surface_distance(tree, cand)
    # prefer deep candidates (they make the largest spheres) but keep a spread
    if len(cand) > target:
        order = np.argsort(-depth)
        keep = np.concatenate(
            [
                order[: target // 2],
                rng.choice(order[target // 2 :], target - target // 2, replace=False),
            ]
        )
        cand, depth = cand[keep], depth[keep]
    return cand, depth


def _greedy_cover(cand, radius, samples, margin):
    """Greedy set cover of samples by balls (cand, radius - margin); returns chosen indices."""
    X = torch.as_tensor(samples)
    C = torch.as_tensor(cand)
    R = torch.as_tensor(radius - margin)
    cover = torch.cdist(C, X) <= R[:, None]  # (Nc, Ns) bool
    coverf = cover.to(torch.float32)
    uncovered = torch.ones(len(X), dtype=torch.float32)
    chosen = []
    # among equal gains prefer the smaller sphere
    tie = torch.as_tensor(radius / (radius.max() + 1e-12) * 1e-3, dtype=torch.float32)
    while bool(uncovered.any()):
        gain = coverf @ uncovered - tie
        k = int(torch.argmax(gain))
        if gain[k] <= 0.5:
            raise AssertionError("greedy cover: no candidate covers the remaining samples")
        chosen.append(k)
        uncovered = uncovered * (~cover[k]).to(torch.float32)
    return chosen


def _shrink(centres, radii, samples, margin):
    """Assign each sample to the sphere covering it with the most slack; shrink each sphere to
    its samples; drop spheres left with none or covered by the others."""
    d = np.linalg.norm(samples[:, None, :] - centres[None], axis=-1)  # (Ns, K)
    for _ in range(2):
        slack = radii[None] - margin - d
        owner = np.argmax(slack, axis=1)
        new = np.zeros_like(radii)
        np.maximum.at(new, owner, d[np.arange(len(samples)), owner] + margin)
        keep = new > 0
        centres, radii, d = centres[keep], new[keep], d[:, keep]
    # drop redundant spheres, smallest first
    order = np.argsort(radii)
    alive = np.ones(len(radii), dtype=bool)
    covered_by = d <= radii[None] - margin + 1e-12  # (Ns, K)
    counts = covered_by.sum(1)
    for k in order:
        mine = covered_by[:, k]
        if np.all(counts[mine] >= 2):
            alive[k] = False
            counts[mine] -= 1
            covered_by[:, k] = False
    return centres[alive], radii[alive]


def _refine(centres, radii, samples, margin, V, F, spacing, config, rng):
    """Move the spheres' centres to cut the volume they add outside the mesh, every sample
    staying covered at every step.

    Each sample belongs to the sphere that covers it with the most slack; a sphere's radius is
    the distance to its farthest sample (+ margin), a function of its centre, so coverage holds
    by construction. The centres follow the gradient of a soft (sigmoid) count of points outside
    the mesh, near it, that the union covers: the excess volume.
    """
    lo = np.minimum(V.min(0), (centres - radii[:, None]).min(0))
    hi = np.maximum(V.max(0), (centres + radii[:, None]).max(0))
    ext = hi - lo
    cell = (np.prod(ext) / 20_000) ** (1 / 3)
    n = np.maximum(1, np.ceil(ext / cell).astype(int))
    grid = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1).reshape(-1, 3)
    pts = lo + (grid + rng.random(grid.shape)) * (ext / n)
    d_union = np.min(np.linalg.norm(pts[:, None] - centres[None], axis=-1) - radii[None], axis=1)
    pts = pts[d_union < 2 * spacing]  # only points the union can reach matter
    pts = pts[~_inside(pts, V, F)]
    if len(pts) == 0:
        return centres, radii
    if len(pts) > 20_000:
        pts = pts[rng.choice(len(pts), size=20_000, replace=False)]

    X = torch.as_tensor(samples, dtype=torch.float32)
    O = torch.as_tensor(pts, dtype=torch.float32)
    c = torch.tensor(centres, dtype=torch.float32, requires_grad=True)
    # Adam, written out (torch.optim costs seconds to import)
    lr, beta1, beta2 = spacing / 4, 0.9, 0.999
    m1, m2 = torch.zeros_like(c), torch.zeros_like(c)
    tau = spacing / 2
    r_prev = torch.as_tensor(radii, dtype=torch.float32)
    K = len(radii)
    best = (float("inf"), centres, radii)

    Xc = [X[:, k : k + 1] for k in range(3)]
    Oc = [O[:, k : k + 1] for k in range(3)]

    def dist(a, b):  # (n, K) distances, coordinate by coordinate (flat elementwise kernels)
        sq = (a[0] - b[:, 0]) ** 2 + (a[1] - b[:, 1]) ** 2 + (a[2] - b[:, 2]) ** 2
        return sq.clamp_min(1e-20).sqrt()

    for step in range(1, config.refine_steps + 1):
        c.grad = None
        d = dist(Xc, c)  # (Ns, K)
        owner = torch.argmax(r_prev - d.detach(), dim=1)
        r = torch.zeros(K, dtype=torch.float32).scatter_reduce(
            0, owner, d.gather(1, owner[:, None]).squeeze(1) + margin, "amax", include_self=False
        )
        excess = torch.sigmoid((r - dist(Oc, c)) / tau).max(dim=1).values.sum()
        value = float(excess.detach())
        if value < best[0]:
            best = (value, c.detach().double().numpy().copy(), r.detach().double().numpy().copy())
        excess.backward()
        with torch.no_grad():
            m1.mul_(beta1).add_(c.grad, alpha=1 - beta1)
            m2.mul_(beta2).addcmul_(c.grad, c.grad, value=1 - beta2)
            step_m1 = m1 / (1 - beta1**step)
            step_m2 = m2 / (1 - beta2**step)
            c -= lr * step_m1 / (step_m2.sqrt() + 1e-12)
        r_prev = r.detach()
    _, centres, radii = best
    keep = radii > 0
    return centres[keep], radii[keep]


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
    fields = {k: v for k, v in asdict(config).items() if k != "cache"}
    h.update(json.dumps(fields, sort_keys=True).encode())
    return h.hexdigest()[:32]


def fit_spheres(mesh, config: SphereFitConfig | None = None) -> SphereFit:
    """Fit conservative spheres to a mesh (a ``trimesh.Trimesh`` or a mesh file).

    Every point of the mesh surface lies within ``config.tolerance`` of the union of the
    returned spheres (certified; see the module docstring). Cached on disk by mesh content.

    Returns:
        SphereFit(spheres (K, 4) float64 as (x, y, z, r) in the mesh frame, report).
    """
    config = config or SphereFitConfig()
    if not isinstance(config, SphereFitConfig):
        raise InputError(f"fit_spheres(config): expected a SphereFitConfig, got {type(config)}")
    V, F = _mesh_arrays(mesh)
    key = _cache_key(V, F, config)
    path = cache_dir() / "spheres" / f"{key}.json"
    if config.cache and path.is_file():
        try:
            data = json.loads(path.read_text())
            spheres = np.asarray(data["spheres"], dtype=np.float64).reshape(-1, 4)
            return SphereFit(spheres, SphereReport(**data["report"]))
        except (ValueError, KeyError, TypeError):
            pass  # a corrupt cache entry is refitted and overwritten
    with _one_thread():
        spheres = _fit(V, F, config)
        report = _report(V, F, spheres, config)
    if config.cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".tmp{os.getpid()}")
            tmp.write_text(json.dumps({"spheres": spheres.tolist(), "report": asdict(report)}))
            tmp.replace(path)
        except OSError:
            pass  # an unwritable cache only costs time
    return SphereFit(spheres, report)


def _report(V, F, spheres, config):
    return _evaluate(V, F, spheres, config.spacing, 50_000, config.seed)


def _fit(V: np.ndarray, F: np.ndarray, config: SphereFitConfig) -> np.ndarray:
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(config.seed)
    spacing = _default_spacing(V, config.spacing)
    tol = config.tolerance
    offset = min(config.offset, config.offset_fraction * float(np.ptp(V, axis=0).max()))
    P, T, face_of_point = surface_subdivision(V, F, spacing)
    tri = V[F]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    normals = fn[face_of_point]
    tree = cKDTree(np.concatenate([P, V]))
    # coverage samples: one surface point per spacing-sized voxel, plus every mesh corner
    vox = np.floor((P - P.min(0)) / spacing).astype(np.int64)
    _, first = np.unique(vox, axis=0, return_index=True)
    samples = np.concatenate([P[np.sort(first)], V])
    # a sample covered with this margin covers the surface within ~spacing/sqrt(3) of it
    margin = max(0.0, spacing / math.sqrt(3.0) - tol)
    margin = min(margin, 0.5 * offset)
    cand, depth = _candidates(V, F, P, normals, tree, spacing, config, rng)
    radius = depth + offset
    # a sample no inner candidate covers is its own fallback (a sphere of radius offset on the
    # surface, which stays within offset of the mesh)
    uncoverable = np.ones(len(samples), dtype=bool)
    for s in range(0, len(cand), 512):
        d = np.linalg.norm(samples[:, None] - cand[None, s : s + 512], axis=-1)
        uncoverable &= ~(d <= radius[None, s : s + 512] - margin).any(axis=1)
    cand = np.concatenate([cand, samples[uncoverable]])
    radius = np.concatenate([radius, np.full(int(uncoverable.sum()), offset)])
    chosen = _greedy_cover(cand, radius, samples, margin)
    centres, radii = _shrink(cand[chosen], radius[chosen], samples, margin)
    if config.refine_steps > 0:
        centres, radii = _refine(centres, radii, samples, margin, V, F, spacing, config, rng)
        centres, radii = _shrink(centres, radii, samples, margin)
    # certify the whole surface; grow spheres where needed (each round only grows)
    corners = P[T]
    for _ in range(4):
        failing, best, _, _ = _certify(corners, centres, radii, tol)
        if len(failing) == 0:
            break
        need = np.linalg.norm(failing - centres[best][:, None], axis=-1).max(1) - tol
        grow = radii.copy()
        np.maximum.at(grow, best, need * (1 + 1e-9) + 1e-12)
        radii = grow
    else:
        raise AssertionError("sphere certification did not converge")
    return np.concatenate([centres, radii[:, None]], axis=1)
