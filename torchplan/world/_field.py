"""Distance fields on regular grids: triangle meshes and point clouds as trilinear lookups.

A world's meshes and point clouds can be baked once into one grid of signed distances (meshes:
negative inside; point clouds: distance to the nearest point minus the point radius), then looked
up on the device by trilinear interpolation. Every node holds a **lower bound** of the true
distance, and the lookup stays a lower bound everywhere:

* Trilinear interpolation of node values ``v_i <= d(c_i)`` of a 1-Lipschitz ``d`` exceeds
  ``d(x)`` by at most ``sum_i w_i |c_i - x| <= h sqrt(3) / 2`` (``h`` the spacing), so that much
  is subtracted from every node: the lookup never exceeds the true (unsigned) distance.
* Mesh distances near the surface are exact closest-point queries on a bounding-volume
  hierarchy (:class:`~torchplan.world._mesh.MeshQuery`); no surface is subdivided. Blocks of
  ``2^l`` nodes per side are refined from the top: a block whose centre is farther from the
  surface than ``2^l h sqrt(3) / 2`` holds no node within ``h sqrt(3) / 2`` of it and is not
  refined. The nodes of the finest refined blocks (2 x 2 x 2) get exact distances; they include
  every node within ``h sqrt(3) / 2`` of the surface (the set ``S``), so every surface point has
  a node of ``S`` within that distance.
* Elsewhere a node's distance is at least its Euclidean distance to ``S`` (scipy's exact
  distance transform) minus ``h sqrt(3) / 2``, so no node is more than ``h sqrt(3)`` below
  its true distance, and no lookup more than ``2 h sqrt(3)`` (``h sqrt(3)`` where the nodes
  around it are exact). Inside, the node holds minus (that distance plus ``h sqrt(3) / 2``): a
  depth, not a bound (any negative value is inside).
* Signs: the pseudo-normal of the closest feature for exact nodes and for blocks near the
  surface; the generalised winding number (> 1/2 inside) at the centre of each block farther
  out, one query per block (see :mod:`torchplan.world._mesh`). Meshes need not be closed.
* Finally the node values are lowered to their lower envelope with slope 1 along the grid axes
  (``v(n) <= v(m) + h |n - m|_1``): a no-op for exact distances, it removes the jumps a sign
  flip across a hole of an unclosed mesh would leave, so the grid's Lipschitz constant stays
  small (at most sqrt(3) inside the grid), and only ever lowers values.
* Point clouds: exact nearest-point distances (scipy's cKDTree), in chunks of nodes.

Memory is bounded by the grid (``max_nodes``; about 40 bytes per node at the peak, the distance
transform), not by the mesh: queries run in chunks.

Outside the grid the lookup returns ``max(d(c) - e, min(d(c), padding) + e)``, where ``c`` is
the nearest grid point, ``d(c)`` the lookup there and ``e = |p - c|``: both terms are lower
bounds of the true distance (all geometry lies ``padding`` inside the grid), and the value is
continuous across the grid boundary.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from torchplan.errors import InputError

__all__ = ["MAX_FIELD_NODES", "FieldGrid", "build_field", "field_distance", "grid_shape"]

MAX_FIELD_NODES = 40_000_000
# top block size of the refinement, in nodes per side (2**_TOP_LEVEL)
_TOP_LEVEL = 4
# refined blocks at levels up to this one take their sign from the closest feature's normal;
# coarser ones from the winding number at their centre
_NORMAL_SIGN_LEVEL = 2
_HALF_DIAG = math.sqrt(3) / 2
# float32 rounding allowance of a lookup, per metre of coordinate and value magnitude
_ROUNDING = 16 * float(np.finfo(np.float32).eps)
# nodes per chunk of point-cloud queries
_NODE_CHUNK = 1 << 21


class FieldGrid:
    """Host-side result of :func:`build_field`: values (X, Y, Z), origin (3,), spacing, padding."""

    def __init__(self, values: np.ndarray, origin: np.ndarray, spacing: float, padding: float):
        self.values = values
        self.origin = origin
        self.spacing = spacing
        self.padding = padding


def grid_shape(lo: np.ndarray, hi: np.ndarray, spacing: float) -> tuple[int, int, int]:
    """Nodes per axis of a grid from ``lo`` to at least ``hi`` at ``spacing``."""
    return tuple(math.ceil((h - l) / spacing) + 1 for l, h in zip(lo, hi))


def _nodes(lo: np.ndarray, h: float, index: np.ndarray) -> torch.Tensor:
    """World coordinates (N, 3) float64 of node indices (N, 3)."""
    return torch.as_tensor(lo + h * index.astype(np.float64))


def _blocks_down(query, lo, dims, h, log) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """Refine blocks from the top level to single nodes (see the module docstring).

    Returns the exact nodes' flat indices, their distances and signs, and per level the
    resolved blocks (level, block indices (B, 3), signs (B,)).
    """
    dims_a = np.asarray(dims)
    top = 1 << _TOP_LEVEL
    counts = -(-dims_a // top)
    blocks = np.stack(np.meshgrid(*[np.arange(n) for n in counts], indexing="ij"), -1)
    blocks = blocks.reshape(-1, 3)
    resolved = []
    for level in range(_TOP_LEVEL, 0, -1):
        size = 1 << level
        radius = size * h * _HALF_DIAG
        centres = _nodes(lo, h, blocks * size + (size - 1) / 2)
        # a block at level < top is a child of a refined block: its closest feature is within
        # the parent's radius plus the offset, so the normal sign below is well defined
        dist, sign = query.closest(centres, max_dist=4 * radius, sign="normal")
        dist = dist.double().cpu().numpy() - query.slack
        refine = dist <= radius
        done = ~refine
        if level > _NORMAL_SIGN_LEVEL and done.any():
            inside = query.inside(centres[torch.as_tensor(done)]).cpu().numpy()
            block_sign = np.where(inside, -1, 1).astype(np.int8)
        else:
            block_sign = np.where(sign.cpu().numpy()[done] < 0, -1, 1).astype(np.int8)
        resolved.append((level, blocks[done], block_sign))
        log(level, int(blocks.shape[0]), int(refine.sum()))
        children = (blocks[refine][:, None, :] * 2 + _OCTANTS[None]).astype(np.int32)
        children = children.reshape(-1, 3)
        # keep children that hold at least one node of the grid
        blocks = children[(children * (size // 2) < dims_a).all(1)]
    # level 0: the single nodes of the refined 2 x 2 x 2 blocks, in chunks of nodes
    flats, dists, signs = [], [], []
    step = max(1, _NODE_CHUNK // 8)
    for i in range(0, blocks.shape[0], step):
        nodes = blocks[i : i + step]
        nodes = nodes[(nodes < dims_a).all(1)]
        dist, sign = query.closest(_nodes(lo, h, nodes), max_dist=4 * h, sign="normal")
        dists.append(np.maximum(dist.cpu().numpy() - np.float32(query.slack), 0.0))
        signs.append(np.where(sign.cpu().numpy() < 0, -1, 1).astype(np.int8))
        flats.append(np.ravel_multi_index(tuple(nodes.T), dims))
    if not flats:
        empty = np.zeros(0)
        return empty.astype(np.int64), empty.astype(np.float32), empty.astype(np.int8), resolved
    return np.concatenate(flats), np.concatenate(dists), np.concatenate(signs), resolved


_OCTANTS = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij"), -1).reshape(8, 3)


def _block_signs(dims, resolved) -> np.ndarray:
    """(X, Y, Z) int8 sign of every node from the resolved blocks containing it (0: none)."""
    out = np.zeros(dims, dtype=np.int8)
    axes = [np.arange(n) for n in dims]
    for level, blocks, signs in resolved:
        if blocks.shape[0] == 0:
            continue
        coarse = np.zeros([-(-n >> level) for n in dims], dtype=np.int8)
        coarse[tuple(blocks.T)] = signs
        up = coarse[np.ix_(*[a >> level for a in axes])]
        np.copyto(out, up, where=out == 0)
    return out


def _lower_envelope(values: np.ndarray, h: float) -> None:
    """In place: ``v(n) = min_m v(m) + h |n - m|_1`` by forward and backward sweeps per axis."""
    for axis in range(3):
        v = np.moveaxis(values, axis, 0)
        for i in range(1, v.shape[0]):  # sequential along the axis, vectorised across it
            np.minimum(v[i], v[i - 1] + h, out=v[i])
        for i in range(v.shape[0] - 2, -1, -1):
            np.minimum(v[i], v[i + 1] + h, out=v[i])


def _distance_to(sources: np.ndarray, h: float) -> np.ndarray:
    """Euclidean distance (float32, metres) from every node to the nearest ``True`` node.

    scipy's exact feature transform (int32 indices of the nearest source), turned into
    distances one slab at a time: its own distance output would take five times the memory.
    """
    from scipy import ndimage

    feature = ndimage.distance_transform_edt(~sources, return_distances=False, return_indices=True)
    out = np.empty(sources.shape, dtype=np.float32)
    ny, nz = sources.shape[1:]
    jj, kk = np.meshgrid(np.arange(ny), np.arange(nz), indexing="ij")
    for i in range(sources.shape[0]):  # one (Y, Z) slab at a time, vectorised within it
        dx = (feature[0, i] - i).astype(np.float32)
        dy = (feature[1, i] - jj).astype(np.float32)
        dz = (feature[2, i] - kk).astype(np.float32)
        out[i] = np.sqrt(dx * dx + dy * dy + dz * dz) * np.float32(h)
    return out


def _mesh_sdf(query, lo: np.ndarray, dims: tuple, h: float, log=None) -> np.ndarray:
    """Lower bounds (float32 (X, Y, Z)) of the meshes' signed distance at the grid nodes."""
    log = log or (lambda *a: None)
    flat, exact, exact_sign, resolved = _blocks_down(query, lo, dims, h, log)
    sign = _block_signs(dims, resolved).reshape(-1)
    sign[flat] = exact_sign
    sign[sign == 0] = 1  # not reached: every node lies in a resolved block or is exact
    near = np.zeros(int(np.prod(dims)), dtype=bool)
    near[flat[exact <= h * _HALF_DIAG]] = True
    if near.any():
        values = _distance_to(near.reshape(dims), h).reshape(-1)
    else:  # no node within half a diagonal of any surface point: the mesh is off the grid
        values = np.full(near.shape, np.inf, dtype=np.float32)
    del near
    slack = np.float32(h * _HALF_DIAG)
    inside = sign < 0
    values -= slack
    values[inside] = -(values[inside] + 2 * slack)
    exact_signed = np.where(exact_sign < 0, -exact, exact).astype(np.float32)
    # an exact node outside keeps the larger of its two lower bounds
    values[flat] = np.where(exact_sign < 0, exact_signed, np.maximum(exact_signed, values[flat]))
    values = values.reshape(dims)
    _lower_envelope(values, np.float32(h))
    return values


def build_field(
    meshes: Sequence,
    points: np.ndarray | None,
    point_radius: float,
    spacing: float,
    padding: float,
    *,
    mesh_query=None,
    max_nodes: int = MAX_FIELD_NODES,
    log=None,
) -> FieldGrid:
    """Bake meshes (a :class:`MeshQuery` of them, world frame) and a point cloud (N, 3) into
    one conservative grid (values are lower bounds, see the module docstring).

    meshes: the trimesh meshes (for their extent); spacing: grid cell size in metres (> 0);
    padding: margin around the geometry in metres (raised to two cells if smaller). Raises
    InputError if the grid would exceed ``max_nodes`` nodes.
    """
    from scipy.spatial import cKDTree

    padding = max(padding, 2 * spacing)
    parts = [np.asarray(m.vertices, dtype=np.float64) for m in meshes]
    if points is not None and len(points):
        parts.append(np.asarray(points, dtype=np.float64))
    allv = np.concatenate(parts, 0)
    lo = allv.min(0) - padding - point_radius
    hi = allv.max(0) + padding + point_radius
    dims = grid_shape(lo, hi, spacing)
    total = dims[0] * dims[1] * dims[2]
    if total > max_nodes:
        raise InputError(
            f"World(meshes/points): a distance grid of {dims} = {total:,} nodes at spacing "
            f"{spacing} m exceeds {max_nodes:,}; pass a larger grid_resolution (or, for "
            "meshes, mesh_mode='exact')"
        )
    values = np.full(dims, np.inf, dtype=np.float32)
    if meshes:
        values = np.minimum(values, _mesh_sdf(mesh_query, lo, dims, spacing, log))
    if points is not None and len(points):
        tree = cKDTree(np.asarray(points, dtype=np.float64))
        flat = values.reshape(-1)
        axes = [lo[i] + spacing * np.arange(dims[i]) for i in range(3)]
        for start in range(0, total, _NODE_CHUNK):
            idx = np.arange(start, min(total, start + _NODE_CHUNK))
            ijk = np.unravel_index(idx, dims)
            nodes = np.stack([axes[a][ijk[a]] for a in range(3)], -1)
            dist, _ = tree.query(nodes, workers=-1)
            flat[idx] = np.minimum(flat[idx], dist - point_radius)
    # the interpolation bound (see above), and float32 rounding of the lookup's arithmetic
    extent = float(np.abs(np.concatenate([lo, hi])).max())
    values -= np.float32(spacing * _HALF_DIAG + _ROUNDING * (1.0 + extent + float(padding)))
    return FieldGrid(values, lo, spacing, padding)


def field_distance(
    points: torch.Tensor,
    values: torch.Tensor,
    origin: torch.Tensor,
    spacing: torch.Tensor,
    dims: torch.Tensor,
    padding: torch.Tensor,
) -> torch.Tensor:
    """Trilinear lookup with the out-of-grid fallback, for P worlds at once.

    points: (P, M, 3); values: (P, X, Y, Z) (each world's grid in the corner of a common padded
    shape); origin: (P, 3); spacing, padding: (P,); dims: (P, 3) int64 (each >= 2).
    Returns (P, M).
    """
    num_worlds, sx, sy, sz = values.shape
    h = spacing.view(-1, 1, 1)
    o = origin.unsqueeze(1)
    top = o + (dims.to(points.dtype).unsqueeze(1) - 1) * h
    inside = torch.minimum(torch.maximum(points, o), top)
    g = (inside - o) / h
    i0 = torch.minimum(g.detach().floor(), dims.unsqueeze(1) - 2).clamp_min(0)
    f = g - i0
    i0 = i0.long()
    flat = values.reshape(-1)
    base = (
        torch.arange(num_worlds, device=points.device).view(-1, 1) * (sx * sy * sz)
        + i0[..., 0] * (sy * sz)
        + i0[..., 1] * sz
        + i0[..., 2]
    )
    fx, fy, fz = f.unbind(-1)
    gx, gy, gz = 1 - fx, 1 - fy, 1 - fz
    out = torch.zeros_like(fx)
    for dx, wx in ((0, gx), (1, fx)):
        for dy, wy in ((0, gy), (1, fy)):
            for dz, wz in ((0, gz), (1, fz)):
                corner = flat[base + (dx * sy * sz + dy * sz + dz)]
                out = out + corner * (wx * wy * wz)
    excess = (points - inside).norm(dim=-1)
    outside = torch.maximum(out - excess, torch.minimum(out, padding.view(-1, 1)) + excess)
    return torch.where(excess > 0, outside, out)
