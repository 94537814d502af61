"""The sphere fitter's construction: candidate centres inside the mesh, a greedy set cover of
the surface samples, shrinking, gradient refinement, and growth until the certificate passes.

Memory is bounded by a byte budget: the cover is held as a sparse incidence (which candidate
covers which sample), built in blocks; every (samples x spheres) distance is computed in
blocks of rows. Blocks never change results (each value is computed element by element).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
import torch

from torchplan.errors import InputError
from torchplan.robot._fit_surface import certify, inside, rows_per_block, surface_subdivision

__all__ = ["FitLengths", "fit_sphere_set", "greedy_cover", "incidence", "refine", "shrink"]


@dataclass(frozen=True)
class FitLengths:
    """The lengths a fit runs with, in the mesh's units (defaults resolved for its size).

    Attributes:
        tolerance: certified bound on any surface point's distance outside the spheres.
        offset: how far a candidate sphere reaches outside the mesh (capped by
            ``offset_fraction`` of the longest extent).
        spacing: longest edge of the surface sub-triangles (samples and certificates).
        unit: the mesh unit the defaults were scaled by (1.0: metres).
    """

    tolerance: float
    offset: float
    spacing: float
    unit: float


def pair_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) distances, coordinate by coordinate (exact per element, so blocks of
    rows give the same values as the whole)."""
    d = a[:, None, 0] - b[None, :, 0]
    out = d * d
    for k in (1, 2):
        d = a[:, None, k] - b[None, :, k]
        out += d * d
    return np.sqrt(out, out=out)


def _candidates(V, F, P, normals, tree, spacing, config, rng, budget):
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
    cand = cand[inside(cand, V, F, budget)]
    if len(cand) > 2 * target:
        cand = cand[rng.choice(len(cand), size=2 * target, replace=False)]
    depth, _ = tree.query(cand, k=1)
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


_BYTES_PER_PAIR = 4  # an int32 sample index per (candidate, sample) pair of the incidence


def incidence(tree, cand, reach, budget, what="fit_spheres"):
    """The cover as a sparse incidence: for every candidate, the samples within ``reach`` of
    it (``tree``: a cKDTree of the samples), as (row pointers (Nc + 1,) int64, sample indices
    int32 ascending within a row). InputError when it exceeds half the budget."""
    counts = tree.query_ball_point(cand, reach, return_length=True)
    total = int(counts.sum())
    if _BYTES_PER_PAIR * total > 0.5 * budget:
        raise InputError(
            f"{what}: the set cover of {len(cand)} candidates (max_candidates) over "
            f"{tree.n} surface samples (spacing) holds {total:,} pairs, about "
            f"{_BYTES_PER_PAIR * total / 1e9:.3g} GB, over half the memory_budget of "
            f"{budget / 1e9:.3g} GB; use a larger spacing, fewer max_candidates or a larger "
            "memory_budget"
        )
    row_ptr = np.zeros(len(cand) + 1, dtype=np.int64)
    np.cumsum(counts, out=row_ptr[1:])
    cols = np.empty(total, dtype=np.int32)
    # query in blocks of about 1M pairs (the query returns Python lists: ~36 B a pair)
    start = 0
    while start < len(cand):
        end = int(np.searchsorted(row_ptr, row_ptr[start] + 1_000_000, side="right")) - 1
        end = min(max(end, start + 1), len(cand))
        hits = tree.query_ball_point(cand[start:end], reach[start:end], return_sorted=True)
        for k, h in enumerate(hits, start):
            cols[row_ptr[k] : row_ptr[k + 1]] = h
        start = end
    return row_ptr, cols


def greedy_cover(row_ptr, cols, num_samples, radius):
    """Greedy set cover of the samples by the candidates of an :func:`incidence`; returns the
    chosen candidate indices.

    Each round takes the candidate covering the most uncovered samples (ties: the smaller
    sphere, then the lower index). Lazily: a candidate's count only falls as samples get
    covered, so stale counts are upper bounds; the best by its stale count is recounted, and
    taken once its fresh count still leads (the same choices as recounting every candidate
    every round, at a fraction of the work, and without the transposed incidence).
    """
    tie = (radius / (radius.max() + 1e-12) * 1e-3).astype(np.float32)
    counts = np.diff(row_ptr)
    uncovered = np.ones(num_samples, dtype=bool)
    remaining = num_samples
    # heap of (-gain, index): the largest gain first, then the lowest index
    heap = [(-float(np.float32(c) - t), k) for k, (c, t) in enumerate(zip(counts, tie))]
    heapq.heapify(heap)
    chosen = []
    while remaining > 0:
        if not heap:
            raise AssertionError("greedy cover: no candidate covers the remaining samples")
        _, k = heapq.heappop(heap)
        mine = cols[row_ptr[k] : row_ptr[k + 1]]
        fresh = (-float(np.float32(np.count_nonzero(uncovered[mine])) - tie[k]), k)
        if heap and fresh > heap[0]:
            heapq.heappush(heap, fresh)
            continue
        if -fresh[0] <= 0.5:
            raise AssertionError("greedy cover: no candidate covers the remaining samples")
        chosen.append(k)
        remaining -= int(np.count_nonzero(uncovered[mine]))
        uncovered[mine] = False
    return chosen


def _owners(samples, centres, radii, margin, budget):
    """For each sample, the sphere covering it with the most slack and the distance to it."""
    owner = np.empty(len(samples), dtype=np.int64)
    dist = np.empty(len(samples))
    block = rows_per_block(40.0 * len(centres), budget)
    for s in range(0, len(samples), block):
        d = pair_dist(samples[s : s + block], centres)
        o = np.argmax(radii[None] - margin - d, axis=1)
        owner[s : s + block] = o
        dist[s : s + block] = d[np.arange(len(o)), o]
    return owner, dist


def shrink(centres, radii, samples, margin, budget=2e9):
    """Assign each sample to the sphere covering it with the most slack; shrink each sphere to
    its samples; drop spheres left with none or covered by the others."""
    for _ in range(2):
        owner, dist = _owners(samples, centres, radii, margin, budget)
        new = np.zeros_like(radii)
        np.maximum.at(new, owner, dist + margin)
        keep = new > 0
        centres, radii = centres[keep], new[keep]
    # covered_by[k]: the samples sphere k covers (sphere-major, one row per sphere)
    covered_by = np.empty((len(radii), len(samples)), dtype=bool)
    block = rows_per_block(40.0 * len(centres), budget)
    for s in range(0, len(samples), block):
        d = pair_dist(samples[s : s + block], centres)
        covered_by[:, s : s + block] = (d <= radii[None] - margin + 1e-12).T
    # drop redundant spheres, smallest first
    counts = covered_by.sum(0)
    alive = np.ones(len(radii), dtype=bool)
    for k in np.argsort(radii):
        mine = covered_by[k]
        if np.all(counts[mine] >= 2):
            alive[k] = False
            counts[mine] -= 1
    return centres[alive], radii[alive]


_NEAR = 8


def _near_spheres(samples, centres, radii, margin, k, budget) -> np.ndarray:
    """(Ns, min(k, K)) int64: per sample, the spheres covering it with the most slack."""
    k = min(k, len(radii))
    out = np.empty((len(samples), k), dtype=np.int64)
    block = rows_per_block(40.0 * len(centres), budget)
    for s in range(0, len(samples), block):
        d = pair_dist(samples[s : s + block], centres)
        slack = radii[None] - margin - d
        part = np.argpartition(-slack, k - 1, axis=1)[:, :k] if k < len(radii) else None
        out[s : s + block] = part if part is not None else np.arange(k)[None]
    return out


def _torch_dist(a: list[torch.Tensor], b: torch.Tensor) -> torch.Tensor:
    """(n, K) distances of points given as coordinate columns a[k] (n, 1) to centres b (K, 3)."""
    sq = (a[0] - b[:, 0]) ** 2 + (a[1] - b[:, 1]) ** 2 + (a[2] - b[:, 2]) ** 2
    return sq.clamp_min(1e-20).sqrt()


def _outside_points(centres, radii, V, F, spacing, rng, budget, limit):
    """Up to ``limit`` jittered-grid points outside the mesh within 2 spacing of the union."""
    lo = np.minimum(V.min(0), (centres - radii[:, None]).min(0))
    hi = np.maximum(V.max(0), (centres + radii[:, None]).max(0))
    ext = hi - lo
    cell = (np.prod(ext) / 20_000) ** (1 / 3)
    n = np.maximum(1, np.ceil(ext / cell).astype(int))
    grid = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1).reshape(-1, 3)
    pts = lo + (grid + rng.random(grid.shape)) * (ext / n)
    d_union = np.empty(len(pts))
    block = rows_per_block(40.0 * len(centres), budget)
    for s in range(0, len(pts), block):
        d = pair_dist(pts[s : s + block], centres) - radii[None]
        d_union[s : s + block] = d.min(axis=1)
    pts = pts[d_union < 2 * spacing]  # only points the union can reach matter
    pts = pts[~inside(pts, V, F, budget)]
    if len(pts) > limit:
        pts = pts[rng.choice(len(pts), size=limit, replace=False)]
    return pts


_EXCESS_BLOCK = 4096  # outside points per autograd block: a fixed size, so results never
# depend on the memory budget (~6 (block, K) float32 tensors live at once)


def _excess_backward(O: torch.Tensor, c: torch.Tensor, r: torch.Tensor, tau: float) -> float:
    """The soft count of outside points O the union (c, r) covers; its gradient accumulated
    into ``c.grad`` (through r too), in fixed blocks of points."""
    r_leaf = r.detach().requires_grad_()
    value = 0.0
    for s in range(0, len(O), _EXCESS_BLOCK):
        o = O[s : s + _EXCESS_BLOCK]
        cols = [o[:, k : k + 1] for k in range(3)]
        excess = torch.sigmoid((r_leaf - _torch_dist(cols, c)) / tau).max(dim=1).values.sum()
        excess.backward()
        value += float(excess.detach())
    r.backward(r_leaf.grad)
    return value


def refine(centres, radii, samples, margin, V, F, spacing, steps, rng, budget=2e9):
    """Move the spheres' centres to cut the volume they add outside the mesh, every sample
    staying covered at every step.

    Each sample belongs to the sphere that covers it with the most slack; a sphere's radius is
    the distance to its farthest sample (+ margin), a function of its centre, so coverage holds
    by construction. The centres follow the gradient of a soft (sigmoid) count of points outside
    the mesh, near it, that the union covers: the excess volume.
    """
    K = len(radii)
    pts = _outside_points(centres, radii, V, F, spacing, rng, budget, 20_000)
    if len(pts) == 0:
        return centres, radii
    X = torch.as_tensor(samples, dtype=torch.float32)
    O = torch.as_tensor(pts, dtype=torch.float32)
    c = torch.tensor(centres, dtype=torch.float32, requires_grad=True)
    # Adam, written out (torch.optim costs seconds to import)
    lr, beta1, beta2 = spacing / 4, 0.9, 0.999
    m1, m2 = torch.zeros_like(c), torch.zeros_like(c)
    tau = spacing / 2
    r_prev = torch.as_tensor(radii, dtype=torch.float32)
    best = (float("inf"), centres, radii)
    # each sample may belong to one of the few spheres covering it with the most slack at the
    # start (coverage holds whichever it belongs to; this only bounds the work per step)
    near = torch.as_tensor(_near_spheres(samples, centres, radii, margin, _NEAR, budget))
    for step in range(1, steps + 1):
        c.grad = None
        with torch.no_grad():
            d = (X[:, None, :] - c[near]).norm(dim=-1)  # (Ns, near)
            owner = near.gather(1, torch.argmax(r_prev[near] - d, dim=1, keepdim=True))[:, 0]
        own = c[owner]  # (Ns, 3): each sample's sphere centre
        sq = ((X - own) ** 2).sum(dim=1)
        d_own = sq.clamp_min(1e-20).sqrt()
        r = torch.zeros(K, dtype=torch.float32).scatter_reduce(
            0, owner, d_own + margin, "amax", include_self=False
        )
        value = _excess_backward(O, c, r, tau)
        if value < best[0]:
            best = (value, c.detach().double().numpy().copy(), r.detach().double().numpy().copy())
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


def _grow_until_certified(P, T, centres, radii, tol, budget):
    """Grow spheres until every sub-triangle passes the certificate (each round only grows)."""
    corners = P[T]
    for _ in range(4):
        failing, best, _, _ = certify(corners, centres, radii, tol, budget=budget)
        if len(failing) == 0:
            return radii
        need = np.linalg.norm(failing - centres[best][:, None], axis=-1).max(1) - tol
        grow = radii.copy()
        np.maximum.at(grow, best, need * (1 + 1e-9) + 1e-12)
        radii = grow
    raise AssertionError("sphere certification did not converge")


def fit_sphere_set(V, F, lengths: FitLengths, config, budget: float):
    """Conservative spheres (K, 4) for the mesh V[F] (the fitter; see ``_fit.py``)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(config.seed)
    spacing, tol = lengths.spacing, lengths.tolerance
    offset = min(lengths.offset, config.offset_fraction * float(np.ptp(V, axis=0).max()))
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
    cand, depth = _candidates(V, F, P, normals, tree, spacing, config, rng, budget)
    radius = depth + offset
    sample_tree = cKDTree(samples)
    row_ptr, cols = incidence(sample_tree, cand, radius - margin, budget)
    # a sample no inner candidate covers is its own fallback (a sphere of radius offset on the
    # surface, which stays within offset of the mesh)
    alone = np.bincount(cols, minlength=len(samples)) == 0
    extra = samples[alone]
    row_ptr2, cols2 = incidence(sample_tree, extra, np.full(len(extra), offset - margin), budget)
    row_ptr = np.concatenate([row_ptr, row_ptr2[1:] + row_ptr[-1]])
    cols = np.concatenate([cols, cols2])
    del cols2
    cand = np.concatenate([cand, extra])
    radius = np.concatenate([radius, np.full(len(extra), offset)])
    chosen = greedy_cover(row_ptr, cols, len(samples), radius)
    del cols
    centres, radii = shrink(cand[chosen], radius[chosen], samples, margin, budget)
    if config.refine_steps > 0:
        centres, radii = refine(
            centres, radii, samples, margin, V, F, spacing, config.refine_steps, rng, budget
        )
        centres, radii = shrink(centres, radii, samples, margin, budget)
    radii = _grow_until_certified(P, T, centres, radii, tol, budget)
    return np.concatenate([centres, radii[:, None]], axis=1)
