"""A robot's link meshes arranged behind its spheres: the spheres are the leaves of a BVH.

Built once per robot (on the CPU, in float64, cached), then moved to the checker's device:

* every link triangle in its link's frame, with a bounding sphere per triangle;
* per link, the **coverage** ``delta``: every point of the link's mesh lies within ``delta`` of
  one of the link's spheres (0 for conservative spheres). It is proven, not sampled: each
  triangle is cut into sub-triangles of edges at most ``spacing``, and a sub-triangle whose three
  corners lie in one sphere grown by ``delta`` lies in it wholly (balls are convex);
* per sphere, the triangles of its link that meet it grown by ``delta`` (its *triangle list*) and
  the vertices of those triangles. A mesh point that touches something lies in some sphere grown
  by ``delta``, so that sphere clears the same thing by at most ``delta``, and the point's
  triangle is on that sphere's list: the exact tests of the spheres that come within
  ``margin + delta`` of a contact see every triangle that can make it;
* per closed link mesh, a few **inner spheres**: balls wholly inside the mesh's solid (centres
  of winding number one, radius below the distance to every triangle). Two links whose inner
  spheres overlap have overlapping solids, so their surfaces meet unless one holds the other:
  a cheap proof of collision that spares the triangle tests.
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from torchplan.collision._trigeom import barycentric_point, closest_on_triangle

__all__ = ["MeshModel", "mesh_model"]

# most sub-triangle corners x spheres per coverage block (bounds setup memory)
_COVERAGE_BLOCK = 1 << 20
# most sub-divisions of one triangle's edge for the coverage proof
_MAX_SUBDIVISION = 256
_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 8


class MeshModel:
    """Link meshes behind a robot's S spheres (see the module docstring), on one device.

    Attributes (T triangles, S spheres, L links):
        tri: (T, 3, 3) triangles (rows are vertices) in their links' frames.
        tri_link: (T,) int64 link of each triangle; triangles are sorted by link.
        tri_centre, tri_radius: (T, 3), (T,) a bounding sphere of each triangle.
        link_ptr: (L + 1,) int64, link l's triangles are ``link_ptr[l]:link_ptr[l + 1]``.
        link_closed: (L,) bool, the link's mesh is watertight (encloses a volume).
        link_lo, link_hi: (L, 3) the link mesh's bounding box in its frame.
        list_ptr, list_tri: CSR (S + 1,), (nnz,) int64: the triangle list of each sphere.
        vert_ptr, vert: CSR (S + 1,), (nv, 3): the vertices of each sphere's triangles.
        delta: (S,) the coverage of each sphere's link (m, >= 0).
        has_mesh: (S,) bool, the sphere's link has a mesh (spheres of links without one keep the
            spheres' verdict).
        sphere_links: (S,) int64.
        inner: (I, 4) inner spheres (centre, radius) in their links' frames.
        inner_link: (I,) int64 link of each inner sphere.
    """

    tri: torch.Tensor
    tri_link: torch.Tensor
    tri_centre: torch.Tensor
    tri_radius: torch.Tensor
    link_ptr: torch.Tensor
    link_closed: torch.Tensor
    link_lo: torch.Tensor
    link_hi: torch.Tensor
    list_ptr: torch.Tensor
    list_tri: torch.Tensor
    vert_ptr: torch.Tensor
    vert: torch.Tensor
    delta: torch.Tensor
    has_mesh: torch.Tensor
    sphere_links: torch.Tensor
    inner: torch.Tensor
    inner_link: torch.Tensor
    link_delta: dict[str, float] | None

    _TENSORS = (
        "tri",
        "tri_link",
        "tri_centre",
        "tri_radius",
        "link_ptr",
        "link_closed",
        "link_lo",
        "link_hi",
        "list_ptr",
        "list_tri",
        "vert_ptr",
        "vert",
        "delta",
        "has_mesh",
        "sphere_links",
        "inner",
        "inner_link",
    )

    def __init__(self, **tensors: Any) -> None:
        for name in self._TENSORS:
            setattr(self, name, tensors[name])
        self.link_delta = tensors.get("link_delta")
        self.num_links = int(self.link_ptr.numel() - 1)

    @property
    def num_triangles(self) -> int:
        return int(self.tri.shape[0])

    @property
    def list_count(self) -> torch.Tensor:
        """(S,) int64 triangles on each sphere's list."""
        return self.list_ptr[1:] - self.list_ptr[:-1]

    @property
    def vert_count(self) -> torch.Tensor:
        """(S,) int64 vertices of each sphere's triangles."""
        return self.vert_ptr[1:] - self.vert_ptr[:-1]

    def to(self, device: torch.device | str, dtype: torch.dtype) -> MeshModel:
        out = {}
        for name in self._TENSORS:
            v = getattr(self, name)
            out[name] = v.to(device=device, dtype=dtype) if v.is_floating_point() else v.to(device)
        out["link_delta"] = self.link_delta
        return MeshModel(**out)


def _coverage(tris: np.ndarray, spheres: np.ndarray, spacing: float) -> float:
    """The smallest delta (>= 0) proven for triangles (n, 3, 3) and spheres (k, 4): pieces are
    split in four at their edge midpoints while no single sphere holds all three corners and
    their edges are longer than ``spacing``; a piece's corners in one sphere grown by d put the
    whole piece in it (balls are convex), and splitting never raises the d a piece needs."""
    if len(tris) == 0:
        return 0.0
    if len(spheres) == 0:
        return math.inf
    centres = torch.as_tensor(spheres[:, :3])
    radii = torch.as_tensor(spheres[:, 3])
    pieces = torch.as_tensor(tris)
    worst = 0.0
    while pieces.shape[0]:  # setup only: one round per halving of the pieces' edges
        need = torch.empty(pieces.shape[0], dtype=pieces.dtype)
        step = max(1, _COVERAGE_BLOCK // (3 * len(spheres)))
        for i in range(0, pieces.shape[0], step):
            part = pieces[i : i + step]
            gap = (part.reshape(-1, 1, 3) - centres).norm(dim=-1) - radii  # (3n, k)
            gap = gap.view(-1, 3, len(spheres))
            need[i : i + step] = gap.amax(1).amin(-1)
            # a corner itself needs its nearest sphere's gap: delta is at least that
            worst = max(worst, float(gap.amin(-1).max()))
        longest = (pieces - pieces.roll(-1, 1)).norm(dim=-1).amax(-1)
        final = longest <= spacing
        if bool(final.any()):
            worst = max(worst, float(need[final].max()))
        # pieces needing no more than is already proven necessary cannot raise delta
        pieces = pieces[(need > worst) & ~final]
        if pieces.shape[0]:
            a, b, c = pieces.unbind(1)
            ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
            pieces = torch.cat(
                [torch.stack(x, 1) for x in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
            )
    # rounding headroom: the proof is exact, the arithmetic is float64
    return worst * (1 + 1e-9) + 1e-12 if worst > 0 else 0.0


# grid points per axis of a link's bounding box tried as inner-sphere centres
_INNER_GRID = 12
# most inner spheres per link
_INNER_MAX = 24


def _inner_spheres(tris: np.ndarray) -> np.ndarray:
    """Up to ``_INNER_MAX`` balls (k, 4) inside the solid of a closed mesh's triangles (n, 3, 3):
    grid points of winding number one, radius just below their distance to the nearest
    triangle, the largest first, each centre outside the balls already taken."""
    t = torch.as_tensor(tris)
    lo, hi = t.reshape(-1, 3).amin(0), t.reshape(-1, 3).amax(0)
    axes = [torch.linspace(float(a), float(b), _INNER_GRID + 2)[1:-1] for a, b in zip(lo, hi)]
    grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3).double()
    rel = t.unsqueeze(0) - grid[:, None, None, :]  # (G, n, 3, 3)
    a, b, c = rel.unbind(-2)
    la, lb, lc = a.norm(dim=-1), b.norm(dim=-1), c.norm(dim=-1)
    det = (a * torch.linalg.cross(b, c)).sum(-1)
    den = la * lb * lc + (a * b).sum(-1) * lc + (a * c).sum(-1) * lb + (b * c).sum(-1) * la
    winding = (2 * torch.atan2(det, den)).sum(-1) / (4 * math.pi)
    inside = winding.abs() > 0.5
    p = grid[inside]
    if p.shape[0] == 0:
        return np.zeros((0, 4))
    pe = p[:, None, :].expand(-1, t.shape[0], 3)
    w = closest_on_triangle(pe, t[None, :, 0], t[None, :, 1], t[None, :, 2])
    near = barycentric_point(w, t[None, :, 0], t[None, :, 1], t[None, :, 2])
    dist = (near - pe).norm(dim=-1).amin(-1)
    # rounding headroom: the ball must stay strictly inside
    radius = (dist * (1 - 1e-6) - 1e-9).numpy()
    points = p.numpy()
    chosen: list[np.ndarray] = []
    for k in np.argsort(-radius):  # setup only: at most the grid's points
        if radius[k] <= 0 or len(chosen) == _INNER_MAX:
            break
        if all(np.linalg.norm(points[k] - q[:3]) > q[3] for q in chosen):
            chosen.append(np.append(points[k], radius[k]))
    return np.asarray(chosen).reshape(-1, 4)


def _build(
    link_names: list[str],
    meshes: Mapping,
    spheres_local: np.ndarray,
    sphere_links: np.ndarray,
    spacing: float,
) -> MeshModel:
    num_links, num_spheres = len(link_names), len(spheres_local)
    tris, tri_link, link_ptr = [], [], [0]
    closed = np.zeros(num_links, bool)
    lo, hi = np.zeros((num_links, 3)), np.zeros((num_links, 3))
    link_delta = np.zeros(num_links)
    inner, inner_link = [np.zeros((0, 4))], [np.zeros(0, np.int64)]
    for k, name in enumerate(link_names):  # setup only: once per link
        mesh = meshes.get(name)
        if mesh is not None and len(mesh.faces):
            t = np.asarray(mesh.vertices, float)[np.asarray(mesh.faces, np.int64)]
            tris.append(t)
            tri_link.append(np.full(len(t), k))
            closed[k] = bool(mesh.is_watertight)
            lo[k], hi[k] = t.reshape(-1, 3).min(0), t.reshape(-1, 3).max(0)
            link_delta[k] = _coverage(t, spheres_local[sphere_links == k], spacing)
            if closed[k]:
                balls = _inner_spheres(t)
                inner.append(balls)
                inner_link.append(np.full(len(balls), k, np.int64))
        link_ptr.append(
            link_ptr[-1] + (len(tris[-1]) if mesh is not None and len(mesh.faces) else 0)
        )
    tri = np.concatenate(tris) if tris else np.zeros((0, 3, 3))
    tri_owner = np.concatenate(tri_link) if tri_link else np.zeros(0, np.int64)
    centre = tri.mean(1)
    radius = np.linalg.norm(tri - centre[:, None], axis=-1).max(-1) * (1 + 1e-9) + 1e-12
    tri_t = torch.as_tensor(tri)
    delta = link_delta[sphere_links] if num_spheres else np.zeros(0)
    has_mesh = np.array([link_ptr[k + 1] > link_ptr[k] for k in sphere_links.tolist()], bool)
    lists, verts = [], []
    for s in range(num_spheres):  # setup only: once per sphere
        k = int(sphere_links[s])
        a, b = link_ptr[k], link_ptr[k + 1]
        if not has_mesh[s] or not math.isfinite(delta[s]):
            lists.append(np.zeros(0, np.int64))
            verts.append(np.zeros((0, 3)))
            continue
        c = torch.as_tensor(spheres_local[s, :3]).expand(b - a, 3)
        tt = tri_t[a:b]
        w = closest_on_triangle(c, tt[:, 0], tt[:, 1], tt[:, 2])
        d = (barycentric_point(w, tt[:, 0], tt[:, 1], tt[:, 2]) - c).norm(dim=-1).numpy()
        near = np.flatnonzero(d <= spheres_local[s, 3] + delta[s] + 1e-9) + a
        lists.append(near)
        verts.append(np.unique(tri[near].reshape(-1, 3), axis=0))
    count = np.array([len(x) for x in lists], np.int64)
    vcount = np.array([len(x) for x in verts], np.int64)
    return MeshModel(
        tri=tri_t,
        tri_link=torch.as_tensor(tri_owner, dtype=torch.int64),
        tri_centre=torch.as_tensor(centre),
        tri_radius=torch.as_tensor(radius),
        link_ptr=torch.as_tensor(np.asarray(link_ptr, np.int64)),
        link_closed=torch.as_tensor(closed),
        link_lo=torch.as_tensor(lo),
        link_hi=torch.as_tensor(hi),
        list_ptr=torch.as_tensor(np.concatenate([[0], np.cumsum(count)])),
        list_tri=torch.as_tensor(np.concatenate(lists) if lists else np.zeros(0, np.int64)),
        vert_ptr=torch.as_tensor(np.concatenate([[0], np.cumsum(vcount)])),
        vert=torch.as_tensor(np.concatenate(verts) if verts else np.zeros((0, 3))),
        delta=torch.as_tensor(np.where(np.isfinite(delta), delta, 0.0)),
        has_mesh=torch.as_tensor(has_mesh & np.isfinite(delta)),
        sphere_links=torch.as_tensor(sphere_links, dtype=torch.int64),
        inner=torch.as_tensor(np.concatenate(inner)),
        inner_link=torch.as_tensor(np.concatenate(inner_link)),
        link_delta={link_names[k]: float(link_delta[k]) for k in range(num_links)},
    )


def mesh_model(
    link_names: list[str],
    meshes: Mapping,
    spheres_local: torch.Tensor,
    sphere_links: torch.Tensor,
    spacing: float,
) -> MeshModel:
    """The :class:`MeshModel` (CPU, float64) of meshes ``{link name: trimesh in its frame}``
    behind spheres (S, 4) in link frames on links ``sphere_links`` (S,); cached by the meshes'
    identity and the spheres' values."""
    spheres = spheres_local.detach().to("cpu", torch.float64).numpy()
    links = sphere_links.detach().cpu().numpy().astype(np.int64)
    digest = hashlib.sha1(spheres.tobytes() + links.tobytes()).hexdigest()
    key = (
        tuple(link_names),
        tuple(sorted((name, id(mesh)) for name, mesh in meshes.items())),
        digest,
        float(spacing),
    )
    hit = _CACHE.get(key)
    if hit is not None:
        _CACHE.move_to_end(key)
        return hit[0]
    model = _build(list(link_names), meshes, spheres, links, spacing)
    _CACHE[key] = (model, dict(meshes))  # the meshes stay referenced while their ids key it
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return model
