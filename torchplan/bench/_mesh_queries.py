"""Closest-point libraries compared on one triangle mesh: speed and accuracy.

Each library answers the distance from query points to the mesh: points near the surface
(surface samples moved by 3 cm normal noise) and points uniform in the mesh's box. Accuracy is
the largest difference from an exact brute-force distance (every triangle, float64, torch) on
the first 500 points. Libraries that are not installed are left out.
"""

from __future__ import annotations

import time

import numpy as np
import torch

__all__ = ["brute_distance", "compare_libraries"]


def brute_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Exact unsigned point-to-mesh distances (N,) by checking every triangle (float64)."""
    tri = torch.as_tensor(vertices[faces], dtype=torch.float64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    out = []
    for p in torch.as_tensor(points, dtype=torch.float64).split(32):
        out.append(_point_triangle_sq(p[:, None], a[None], b[None], c[None]).amin(1))
    return torch.cat(out).sqrt().numpy()


def _point_triangle_sq(p, a, b, c):
    """Squared distance from points to triangles: the face interior if the projection falls
    inside, else the nearest of the three edges."""
    ab, ac = b - a, c - a
    n = torch.cross(ab, ac, dim=-1)
    nn = (n * n).sum(-1).clamp_min(1e-300)
    ap = p - a
    # barycentric coordinates of the projection onto the plane
    v = (torch.cross(ap, ac, dim=-1) * n).sum(-1) / nn
    w = (torch.cross(ab, ap, dim=-1) * n).sum(-1) / nn
    inside = (v >= 0) & (w >= 0) & (v + w <= 1)
    plane = ((ap * n).sum(-1) ** 2) / nn

    def edge(x, y):
        xy = y - x
        t = (((p - x) * xy).sum(-1) / (xy * xy).sum(-1).clamp_min(1e-300)).clamp(0, 1)
        return ((p - x - t.unsqueeze(-1) * xy) ** 2).sum(-1)

    edges = torch.minimum(torch.minimum(edge(a, b), edge(b, c)), edge(a, c))
    return torch.where(inside, plane, edges)


def _timed(fn, points, limit: int):
    pts = points[:limit]
    fn(pts[:256])  # warm (compilation, caches)
    t0 = time.perf_counter()
    d = fn(pts)
    return len(pts) / (time.perf_counter() - t0), d


def _warp(mesh, sign: str):
    from torchplan.world._mesh import MeshQuery

    query = MeshQuery([mesh], "warp")

    def fn(p):
        d, _ = query.closest(torch.as_tensor(p), max_dist=1e3, sign=sign)
        return d.double().numpy()

    return fn


def _trimesh(mesh):
    import trimesh

    return lambda p: trimesh.proximity.closest_point(mesh, p)[1]


def _fcl(mesh):
    import fcl

    model = fcl.BVHModel()
    model.beginModel(len(mesh.vertices), len(mesh.faces))
    model.addSubModel(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32))
    model.endModel()
    obj = fcl.CollisionObject(model, fcl.Transform())
    probe = fcl.CollisionObject(fcl.Sphere(1e-9), fcl.Transform())
    request = fcl.DistanceRequest()

    def fn(p):
        out = np.empty(len(p))
        for i, x in enumerate(p):  # python-fcl answers one pair per call
            probe.setTransform(fcl.Transform(x))
            out[i] = fcl.distance(probe, obj, request, fcl.DistanceResult())
        return np.maximum(out, 0.0)

    return fn


def _igl(mesh):
    import igl

    v = np.asarray(mesh.vertices, float)
    f = np.asarray(mesh.faces, np.int64)
    return lambda p: np.sqrt(igl.point_mesh_squared_distance(p, v, f)[0])


def compare_libraries(mesh, num_points: int = 50_000, seed: int = 0) -> list[dict]:
    """One row per library: points/s near the surface and uniform, and the largest error (m)."""
    import trimesh

    rng = np.random.default_rng(seed)
    surface, _ = trimesh.sample.sample_surface(mesh, num_points, seed=seed)
    low, high = mesh.bounds
    sets = {
        "near": surface + rng.normal(scale=0.03, size=surface.shape),
        "uniform": rng.uniform(low, high, size=(num_points, 3)),
    }
    check = 500
    reference = {
        k: brute_distance(np.asarray(mesh.vertices), np.asarray(mesh.faces), v[:check])
        for k, v in sets.items()
    }
    makers = {
        "warp wp.Mesh, distance (pseudo-normal sign)": (lambda: _warp(mesh, "normal"), 1.0),
        "warp wp.Mesh, distance + winding number": (lambda: _warp(mesh, "winding"), 1.0),
        "trimesh proximity.closest_point": (lambda: _trimesh(mesh), 0.1),
        "python-fcl distance (one point per call)": (lambda: _fcl(mesh), 0.1),
        "libigl point_mesh_squared_distance": (lambda: _igl(mesh), 1.0),
    }
    rows = []
    for name, (make, share) in makers.items():
        try:
            t0 = time.perf_counter()
            fn = make()
            setup = time.perf_counter() - t0
        except ImportError:
            continue
        row = {"library": name, "setup_s": round(setup, 3)}
        for key, pts in sets.items():
            rate, d = _timed(fn, pts, max(check, int(share * len(pts))))
            row[f"{key}_pts_per_s"] = round(rate)
            row[f"{key}_max_err_m"] = float(np.abs(d[:check] - reference[key]).max())
        rows.append(row)
    return rows
