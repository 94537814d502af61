"""NVIDIA Warp kernels for triangle-mesh queries (the ``mesh`` extra: ``warp-lang``).

Imported only when a mesh query runs with the Warp backend; ``warp`` compiles these kernels on
first use (cached on disk afterwards). Each kernel answers, per query point, the distance to the
closest point of the mesh (found by Warp's bounding-volume hierarchy), and a sign:

* ``closest_normal``: the sign of the angle-weighted pseudo-normal at the closest feature
  (exact for closed meshes; cheap, as it comes with the closest point);
* ``closest_winding``: the sign of ``w - 1/2``, ``w`` the generalised winding number of the
  mesh about the point (robust for meshes that are not closed: a point is inside when the
  mesh wraps it more than half way), evaluated by Warp's hierarchical approximation.

Points farther than ``max_dist`` from the mesh get distance ``max_dist`` (a lower bound) and
sign +1: callers that need the sign of every point pass a ``max_dist`` beyond the mesh.
"""

from __future__ import annotations

import logging
from typing import cast

import warp as wp

# no start-up banner or compile messages on stdout (library code never prints); no adjoint
# kernels (distances take their gradient in torch), which halves the first compile
wp.config.log_level = logging.WARNING
wp.init()
wp.set_module_options({"enable_backward": False})

__all__ = ["build_mesh", "closest_normal", "closest_points", "closest_winding"]


@wp.kernel
def _closest_normal(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    dist: wp.array(dtype=float),
    sign: wp.array(dtype=float),
):
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_sign_normal(mesh, p, max_dist)
    d = max_dist
    s = float(1.0)  # noqa: UP018 (Warp: a typed local may be reassigned in a branch)
    if q.result:
        d = wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v))
        s = q.sign
    dist[i] = d
    sign[i] = s


@wp.kernel
def _closest_winding(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    accuracy: float,
    dist: wp.array(dtype=float),
    sign: wp.array(dtype=float),
):
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist, accuracy, 0.5)
    d = max_dist
    s = float(1.0)  # noqa: UP018 (Warp: a typed local may be reassigned in a branch)
    if q.result:
        d = wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v))
        s = q.sign
    dist[i] = d
    sign[i] = s


@wp.kernel
def _closest_points(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    accuracy: float,
    closest: wp.array(dtype=wp.vec3),
    found: wp.array(dtype=float),
    sign: wp.array(dtype=float),
):
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist, accuracy, 0.5)
    c = p
    f = float(0.0)  # noqa: UP018
    s = float(1.0)  # noqa: UP018 (Warp: a typed local may be reassigned in a branch)
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        f = 1.0
        s = q.sign
    closest[i] = c
    found[i] = f
    sign[i] = s


def build_mesh(vertices, faces, device: str):
    """A ``wp.Mesh`` (its BVH built) of float32 vertices (V, 3) and int32 faces (F, 3) tensors."""
    # from_torch gives an array unless asked for a ctype (return_ctype=True)
    verts = cast(wp.array, wp.from_torch(vertices.contiguous(), dtype=wp.vec3))
    idx = cast(wp.array, wp.from_torch(faces.reshape(-1).contiguous(), dtype=wp.int32))
    with wp.ScopedDevice(device):
        return wp.Mesh(points=verts, indices=idx, support_winding_number=True)


def _launch(kernel, mesh, points, extra, outputs, device: str) -> None:
    if points.shape[0] == 0:
        return
    with wp.ScopedDevice(device):
        wp.launch(
            kernel,
            dim=points.shape[0],
            inputs=[mesh.id, wp.from_torch(points, dtype=wp.vec3), *extra],
            outputs=[wp.from_torch(o) for o in outputs],
        )


def closest_normal(mesh, points, max_dist: float, device: str):
    """points (N, 3) float32 contiguous -> (dist (N,), sign (N,)) float32, pseudo-normal sign."""
    import torch

    dist = torch.empty(points.shape[0], dtype=torch.float32, device=points.device)
    sign = torch.empty_like(dist)
    _launch(_closest_normal, mesh, points, [float(max_dist)], [dist, sign], device)
    return dist, sign


def closest_winding(mesh, points, max_dist: float, device: str, accuracy: float = 2.0):
    """points (N, 3) float32 contiguous -> (dist (N,), sign (N,)) float32, winding-number sign."""
    import torch

    dist = torch.empty(points.shape[0], dtype=torch.float32, device=points.device)
    sign = torch.empty_like(dist)
    extra = [float(max_dist), float(accuracy)]
    _launch(_closest_winding, mesh, points, extra, [dist, sign], device)
    return dist, sign


def closest_points(mesh, points, max_dist: float, device: str, accuracy: float = 2.0):
    """points (N, 3) float32 contiguous -> (closest (N, 3), found (N,), sign (N,)) float32:
    the closest surface point (the point itself where none lies within ``max_dist``), 1 where
    one was found, and the winding-number sign."""
    import torch

    n = points.shape[0]
    closest = torch.empty(n, 3, dtype=torch.float32, device=points.device)
    found = torch.empty(n, dtype=torch.float32, device=points.device)
    sign = torch.empty_like(found)
    if n == 0:
        return closest, found, sign
    with wp.ScopedDevice(device):
        wp.launch(
            _closest_points,
            dim=n,
            inputs=[
                mesh.id,
                wp.from_torch(points, dtype=wp.vec3),
                float(max_dist),
                float(accuracy),
            ],
            outputs=[
                wp.from_torch(closest, dtype=wp.vec3),
                wp.from_torch(found),
                wp.from_torch(sign),
            ],
        )
    return closest, found, sign
