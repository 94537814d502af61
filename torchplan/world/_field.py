"""Distance fields on regular grids: triangle meshes and point clouds as trilinear lookups.

A world's meshes and point clouds are baked once, on the host, into one grid of signed distances
(meshes: negative inside; point clouds: distance to the nearest point minus the point radius),
then looked up on the device by trilinear interpolation. How the grid is built:

* The grid covers the geometry's bounding box grown by ``padding`` (at least two cells).
* Mesh distances: exact point-to-triangle distances from trimesh in a band about two cells wide
  around the surface; farther out, the distance to the exact closest surface point of the nearest
  band node (found by scipy's Euclidean distance transform): an upper bound, close to exact.
* Mesh signs: the nodes within half a cell of the surface form a shell that no 6-connected path
  of nodes can cross; nodes the grid boundary cannot reach through it are inside (holes smaller
  than a cell are sealed). Shell nodes take the sign of their closest triangle's normal.
* Point clouds: exact nearest-point distances (scipy's cKDTree).

Outside the grid the lookup returns ``max(d(c) - e, padding + e)``, where ``c`` is the nearest
grid point and ``e = |p - c|``: both terms are lower bounds of the true distance (all geometry
lies ``padding`` inside the grid), and the value is continuous across the grid boundary.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from torchplan.errors import InputError

__all__ = ["FieldGrid", "build_field", "field_distance"]

MAX_FIELD_NODES = 16_000_000


class FieldGrid:
    """Host-side result of :func:`build_field`: values (X, Y, Z), origin (3,), spacing, padding."""

    def __init__(self, values: np.ndarray, origin: np.ndarray, spacing: float, padding: float):
        self.values = values
        self.origin = origin
        self.spacing = spacing
        self.padding = padding


def _mesh_samples(mesh, spacing: float) -> np.ndarray:
    """Surface points no farther than ``spacing`` from any surface point (subdivided vertices)."""
    import trimesh

    verts, _ = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=spacing)
    return np.asarray(verts, dtype=np.float64)


def _mesh_sdf(mesh, nodes: np.ndarray, lo: np.ndarray, dims: tuple, spacing: float) -> np.ndarray:
    """Signed distance of one mesh at the grid nodes (negative inside), as described above."""
    import trimesh
    from scipy import ndimage

    # the band: nodes within two cells (per axis) of a surface sample, samples half a cell apart
    samples = _mesh_samples(mesh, spacing / 2)
    cells = np.clip(np.rint((samples - lo) / spacing).astype(np.int64), 0, np.array(dims) - 1)
    band = np.zeros(dims, dtype=bool)
    band[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    band = ndimage.binary_dilation(band, structure=np.ones((3, 3, 3), bool), iterations=2)
    band_idx = np.flatnonzero(band)
    closest, exact, tri = trimesh.proximity.closest_point(mesh, nodes[band_idx])
    # everywhere else: the distance to the closest surface point of the nearest band node
    # (exact Euclidean nearest node, scipy's distance transform)
    source = np.full(band.size, -1, dtype=np.int64)
    source[band_idx] = np.arange(band_idx.size)
    nearest = ndimage.distance_transform_edt(~band, return_distances=False, return_indices=True)
    nearest = np.ravel_multi_index(tuple(nearest.reshape(3, -1)), dims)
    dist = np.linalg.norm(nodes - closest[source[nearest]], axis=1)
    dist[band_idx] = exact
    # sign: the shell of nodes within half a cell seals the inside from the grid boundary
    shell = np.zeros(band.size, dtype=bool)
    shell[band_idx] = exact <= 0.5 * spacing * (1 + 1e-9)
    filled = ndimage.binary_fill_holes(shell.reshape(dims)).reshape(-1)
    sign = np.where(filled & ~shell, -1.0, 1.0)
    outward = np.einsum("ij,ij->i", nodes[band_idx] - closest, mesh.face_normals[tri])
    on_shell = shell[band_idx]
    sign[band_idx[on_shell]] = np.where(outward[on_shell] < 0, -1.0, 1.0)
    return sign * dist


def build_field(
    meshes: Sequence,
    points: np.ndarray | None,
    point_radius: float,
    spacing: float,
    padding: float,
) -> FieldGrid:
    """Bake meshes (trimesh.Trimesh, world frame) and a point cloud (N, 3) into one grid.

    spacing: grid cell size in metres (> 0); padding: margin around the geometry in metres
    (raised to two cells if smaller). Raises InputError if the grid would exceed
    ``MAX_FIELD_NODES`` nodes.
    """
    from scipy.spatial import cKDTree

    padding = max(padding, 2 * spacing)
    parts = [np.asarray(m.vertices, dtype=np.float64) for m in meshes]
    if points is not None and len(points):
        parts.append(np.asarray(points, dtype=np.float64))
    allv = np.concatenate(parts, 0)
    lo = allv.min(0) - padding - point_radius
    hi = allv.max(0) + padding + point_radius
    dims = tuple(math.ceil((h - l) / spacing) + 1 for l, h in zip(lo, hi))
    total = dims[0] * dims[1] * dims[2]
    if total > MAX_FIELD_NODES:
        raise InputError(
            f"World(meshes/points): a distance grid of {dims} = {total:,} nodes at spacing "
            f"{spacing} m exceeds {MAX_FIELD_NODES:,}; pass a larger grid_resolution"
        )
    axes = [lo[i] + spacing * np.arange(dims[i]) for i in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    values = np.full(len(nodes), np.inf)
    for mesh in meshes:
        values = np.minimum(values, _mesh_sdf(mesh, nodes, lo, dims, spacing))
    if points is not None and len(points):
        dist, _ = cKDTree(np.asarray(points, dtype=np.float64)).query(nodes, workers=-1)
        values = np.minimum(values, dist - point_radius)
    return FieldGrid(values.reshape(dims), lo, spacing, padding)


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
    outside = torch.maximum(out - excess, padding.view(-1, 1) + excess)
    return torch.where(excess > 0, outside, out)
