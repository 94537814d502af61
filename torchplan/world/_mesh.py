"""Closest-point and inside/outside queries on triangle meshes, by a bounding-volume hierarchy.

:class:`MeshQuery` holds the world's meshes as one triangle set and answers, for batches of
points, the distance to the closest surface point and whether the point is inside. Two backends:

* ``"warp"`` (the ``mesh`` extra, ``warp-lang``): NVIDIA Warp's ``wp.Mesh`` BVH, on the CPU or
  on CUDA, reading and writing torch tensors in place (see :mod:`torchplan.world._warp`).
* ``"trimesh"``: trimesh's proximity queries (an R-tree of triangle boxes, then exact
  point-triangle distances); the winding number is summed over all triangles in chunks. Much
  slower, for small meshes and machines without the extra.

Inside/outside, for meshes that need not be closed: a point is inside when the generalised
winding number ``w`` of the meshes about it exceeds 1/2 (``w`` is 1 inside and 0 outside a
closed mesh, and varies smoothly across holes). Near the surface the sign of the pseudo-normal
at the closest feature is used instead where the caller asks for it (``sign="normal"``): exact
for closed meshes and far cheaper than the winding number.

Distances are computed in float32 by Warp; :attr:`MeshQuery.slack` bounds their rounding error
(metres), and callers that need lower bounds subtract it.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import torch

from torchplan.errors import InputError

__all__ = ["MESH_BACKENDS", "MeshQuery", "warp_available", "winding_number"]

MESH_BACKENDS = ("auto", "warp", "trimesh")
# points per query launch, to bound temporaries
_QUERY_CHUNK = 1 << 20
# point x triangle pairs per chunk of the dense winding number
_WINDING_PAIRS = 1 << 22

_log = logging.getLogger("torchplan")


def warp_available() -> bool:
    """Whether NVIDIA Warp (``warp-lang``, the ``mesh`` extra) can be imported."""
    try:
        import warp  # noqa: F401
    except ImportError:
        return False
    return True


def _require_warp(what: str) -> None:
    if not warp_available():
        raise ImportError(
            f"{what} needs NVIDIA Warp: pip install 'torchplan[mesh]' (warp-lang); without it "
            "use mesh_mode='grid' with mesh_backend='trimesh'"
        )


def winding_number(
    vertices: torch.Tensor, faces: torch.Tensor, points: torch.Tensor
) -> torch.Tensor:
    """Generalised winding number of a triangle mesh about points, summed over every triangle.

    vertices (V, 3), faces (F, 3) int64, points (N, 3), one floating dtype; returns (N,).
    The solid angle of each triangle (Van Oosterom and Strackee's formula) over 4 pi, in chunks
    of points x triangles. O(N F): for small meshes and tests.
    """
    tri = vertices[faces]  # (F, 3, 3)
    out = torch.zeros(points.shape[0], dtype=points.dtype, device=points.device)
    step = max(1, _WINDING_PAIRS // max(1, faces.shape[0]))
    for i in range(0, points.shape[0], step):
        rel = tri.unsqueeze(0) - points[i : i + step, None, None, :]  # (n, F, 3, 3)
        a, b, c = rel.unbind(2)
        la, lb, lc = a.norm(dim=-1), b.norm(dim=-1), c.norm(dim=-1)
        det = (a * torch.cross(b, c, dim=-1)).sum(-1)
        den = la * lb * lc + (a * b).sum(-1) * lc + (b * c).sum(-1) * la + (c * a).sum(-1) * lb
        out[i : i + step] = torch.atan2(det, den).sum(-1) / (2 * math.pi)
    return out


class MeshQuery:
    """Triangle meshes (trimesh, world frame) as one queryable triangle set.

    backend: ``"auto"`` (Warp when installed, else trimesh), ``"warp"`` or ``"trimesh"``.
    device: where Warp runs its queries (points must be there); trimesh runs on the host.
    """

    def __init__(self, meshes, backend: str = "auto", device: torch.device | str = "cpu"):
        if backend not in MESH_BACKENDS:
            raise InputError(
                f"World(mesh_backend): expected one of {MESH_BACKENDS}, got {backend!r}"
            )
        if backend == "auto":
            backend = "warp" if warp_available() else "trimesh"
            if backend == "trimesh":
                _log.info(
                    "torchplan: NVIDIA Warp is not installed; mesh distances use trimesh "
                    "(slow for large meshes; pip install 'torchplan[mesh]')"
                )
        if backend == "warp":
            _require_warp("mesh_backend='warp'")
        verts, faces, offset = [], [], 0
        for m in meshes:
            verts.append(np.asarray(m.vertices, dtype=np.float64))
            faces.append(np.asarray(m.faces, dtype=np.int64) + offset)
            offset += len(m.vertices)
        self.vertices = np.concatenate(verts)
        self.faces = np.concatenate(faces)
        self.backend = backend
        self.device = torch.device(device)
        scale = float(np.abs(self.vertices).max()) + 1.0
        # float32 rounding of coordinates, closest points and lengths, with room to spare
        self.slack = 16 * float(np.finfo(np.float32).eps) * scale
        self._mesh = None
        self._trimesh = None

    @property
    def num_triangles(self) -> int:
        return int(self.faces.shape[0])

    def to(self, device: torch.device | str) -> MeshQuery:
        """The same triangles, queried on ``device``."""
        device = torch.device(device)
        if device == self.device:
            return self
        out = MeshQuery.__new__(MeshQuery)
        out.__dict__.update(self.__dict__)
        out.device, out._mesh = device, None
        return out

    def _warp_mesh(self):
        if self._mesh is None:
            from torchplan.world import _warp

            v = torch.as_tensor(self.vertices, dtype=torch.float32, device=self.device)
            f = torch.as_tensor(self.faces, dtype=torch.int32, device=self.device)
            self._mesh = (_warp.build_mesh(v, f, _warp_device(self.device)), v, f)
        return self._mesh[0]

    def _host_mesh(self):
        if self._trimesh is None:
            import trimesh

            self._trimesh = trimesh.Trimesh(self.vertices, self.faces, process=False)
        return self._trimesh

    # ------------------------------------------------------------------ queries
    def closest(
        self, points: torch.Tensor, max_dist: float, sign: str = "normal"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Unsigned distance (capped at ``max_dist``) and sign (+1 outside, -1 inside) of points.

        points: (N, 3) on this query's device; returns two (N,) float32 tensors there. ``sign``
        is ``"normal"`` (pseudo-normal of the closest feature; +1 beyond ``max_dist``) or
        ``"winding"`` (generalised winding number; +1 beyond ``max_dist`` with Warp).
        """
        pts = points.detach().to(torch.float32).contiguous()
        dists, signs = [], []
        for i in range(0, pts.shape[0], _QUERY_CHUNK):
            d, s = self._closest_chunk(pts[i : i + _QUERY_CHUNK], float(max_dist), sign)
            dists.append(d)
            signs.append(s)
        if not dists:
            empty = pts.new_zeros(0)
            return empty, empty
        return torch.cat(dists), torch.cat(signs)

    def _closest_chunk(self, pts, max_dist, sign):
        if self.backend == "warp":
            from torchplan.world import _warp

            fn = _warp.closest_winding if sign == "winding" else _warp.closest_normal
            return fn(self._warp_mesh(), pts, max_dist, _warp_device(self.device))
        import trimesh

        mesh = self._host_mesh()
        host = pts.cpu().double().numpy()
        closest, dist, tri = trimesh.proximity.closest_point(mesh, host)
        if sign == "winding":
            s = np.where(self.winding(pts).cpu().numpy() > 0.5, -1.0, 1.0)
        else:
            outward = np.einsum("ij,ij->i", host - closest, mesh.face_normals[tri])
            s = np.where((outward < 0) & (dist <= max_dist), -1.0, 1.0)
        d = torch.as_tensor(np.minimum(dist, max_dist), dtype=torch.float32)
        return d.to(pts.device), torch.as_tensor(s, dtype=torch.float32).to(pts.device)

    def signed_distance(self, points: torch.Tensor, max_dist: float | None = None) -> torch.Tensor:
        """Exact signed distance (negative inside by the winding number), differentiable in
        ``points`` (M, 3), minus :attr:`slack`; returns (M,) in the points' dtype.

        The closest points come from the BVH without gradient; the distance to them is taken
        again in torch, so its gradient is the unit vector from the closest point. Points
        farther than ``max_dist`` (default :attr:`reach`) from the surface get ``max_dist``.
        """
        max_dist = self.reach if max_dist is None else float(max_dist)
        parts = []
        for i in range(0, points.shape[0], _QUERY_CHUNK):
            chunk = points[i : i + _QUERY_CHUNK]
            closest, found, sign = self._closest_points(chunk, float(max_dist))
            gap = (chunk - closest.to(chunk.dtype)).norm(dim=-1) - self.slack
            dist = torch.where(found > 0, gap.clamp_min(0.0), gap.new_full((), max_dist))
            parts.append(torch.where(sign < 0, -dist, dist))
        return torch.cat(parts) if parts else points.new_zeros(0)

    def _closest_points(self, pts: torch.Tensor, max_dist: float):
        flat = pts.detach().to(torch.float32).contiguous()
        if self.backend == "warp":
            from torchplan.world import _warp

            return _warp.closest_points(
                self._warp_mesh(), flat, max_dist, _warp_device(self.device)
            )
        import trimesh

        host = flat.cpu().double().numpy()
        closest, dist, _ = trimesh.proximity.closest_point(self._host_mesh(), host)
        sign = torch.where(self.winding(flat).cpu() > 0.5, -1.0, 1.0).float()
        found = torch.as_tensor(dist <= max_dist, dtype=torch.float32)
        closest = torch.as_tensor(closest, dtype=torch.float32)
        return closest.to(pts.device), found.to(pts.device), sign.to(pts.device)

    def inside(self, points: torch.Tensor) -> torch.Tensor:
        """(N, 3) -> (N,) bool: generalised winding number above 1/2, on this query's device."""
        if self.backend == "warp":
            _, sign = self.closest(points, max_dist=self.reach, sign="winding")
            return sign < 0
        return self.winding(points) > 0.5

    def winding(self, points: torch.Tensor) -> torch.Tensor:
        """(N, 3) -> (N,) generalised winding numbers, summed over all triangles (dense; see
        :func:`winding_number`), on this query's device in float64."""
        v = torch.as_tensor(self.vertices)
        f = torch.as_tensor(self.faces)
        return winding_number(v, f, points.detach().cpu().double()).to(points.device)

    @property
    def reach(self) -> float:
        """A distance beyond which no query point of interest lies from the mesh (metres)."""
        return float(np.abs(self.vertices).max()) * 4 + 1e3


def _warp_device(device: torch.device) -> str:
    if device.type == "cuda":
        return f"cuda:{device.index or 0}"
    return "cpu"
