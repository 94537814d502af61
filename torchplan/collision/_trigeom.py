"""Batched exact geometry of triangles: closest points, triangle pairs, convex primitives.

Every function broadcasts over leading dimensions and keeps its inputs' device and dtype.
Points on a triangle are returned as barycentric weights ``(..., 3)`` (non-negative, summing
to 1), so callers can place them in any frame (and differentiate through that frame).

* :func:`closest_on_triangle`: the point of a triangle nearest to a point (Ericson's regions).
* :func:`closest_on_segments`: the nearest points of two segments.
* :func:`triangle_separation`: a lower bound of the distance between two triangles from the
  separating-axis test over their 17 candidate axes; positive exactly when an axis separates
  them, so ``<= 0`` means they intersect (or touch).
* :func:`triangle_distance`: the exact distance between two disjoint triangles (the smallest of
  the 6 vertex-triangle and 9 edge-edge distances) and its closest points.
* :func:`primitive_sdf`: signed distance and a subgradient of boxes, cylinders, capsules and
  balls in their own frames.
* :func:`triangle_primitive_bounds`: certified lower and upper bounds of
  ``min over the triangle of the primitive's signed distance``, by alternating projections
  with a Frank-Wolfe lower bound (the signed distance of a convex set is convex, so at any
  point ``x`` of the triangle, ``f(x) + min_v g . (v - x)`` over the vertices v bounds the
  minimum from below; ``f`` at any visited point bounds it from above).
"""

from __future__ import annotations

import torch

__all__ = [
    "BOX",
    "CAPSULE",
    "CYLINDER",
    "KINDS",
    "SPHERE",
    "barycentric_point",
    "closest_on_segments",
    "closest_on_triangle",
    "primitive_sdf",
    "triangle_distance",
    "triangle_primitive_bounds",
    "triangle_separation",
]

# primitive kinds, in the order obstacle tables list them
BOX, CYLINDER, CAPSULE, SPHERE = 0, 1, 2, 3
KINDS = ("cuboids", "cylinders", "capsules", "spheres")


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1)


def _safe_div(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    """``num / den`` with 0 where ``den`` is 0 (degenerate triangles and segments)."""
    ok = den != 0
    return torch.where(ok, num / torch.where(ok, den, torch.ones_like(den)), torch.zeros_like(num))


def closest_on_triangle(
    p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor
) -> torch.Tensor:
    """Barycentric weights (..., 3) of the point of triangle ``abc`` nearest to ``p``.

    p, a, b, c: (..., 3) broadcastable. The nearer of the projection on the plane (when it
    falls inside a non-degenerate triangle) and the nearest points of the three edges, so
    degenerate triangles (repeated or collinear vertices) are their segments.
    """
    ab, ac = b - a, c - a
    normal = torch.linalg.cross(ab, ac)
    nn = _dot(normal, normal)
    scale = _dot(ab, ab) + _dot(ac, ac)
    flat = nn <= 1e-24 * scale * scale
    # projection on the plane and its weights from the sub-triangle areas
    x = p - _safe_div(_dot(normal, p - a), nn).unsqueeze(-1) * normal
    u = _safe_div(_dot(normal, torch.linalg.cross(b - x, c - x)), nn)
    v = _safe_div(_dot(normal, torch.linalg.cross(c - x, a - x)), nn)
    w = 1 - u - v
    inside = ~flat & (u >= 0) & (v >= 0) & (w >= 0)
    best = torch.where(inside, (p - x).norm(dim=-1), torch.full_like(nn, torch.inf))
    bary = torch.stack([u, v, w], -1)
    zero = torch.zeros_like(u)
    # edges ab, bc, ca: the parameter of the nearest point on each
    for start, end, slot in ((a, b, 0), (b, c, 1), (c, a, 2)):
        d = end - start
        t = _safe_div(_dot(p - start, d), _dot(d, d)).clamp(0, 1)
        dist = (p - start - t.unsqueeze(-1) * d).norm(dim=-1)
        weights = [zero, zero, zero]
        weights[slot], weights[(slot + 1) % 3] = 1 - t, t
        better = dist < best
        best = torch.where(better, dist, best)
        bary = torch.where(better.unsqueeze(-1), torch.stack(weights, -1), bary)
    bary = bary.clamp_min(0)
    return bary / bary.sum(-1, keepdim=True).clamp_min(torch.finfo(bary.dtype).tiny)


def barycentric_point(bary: torch.Tensor, a, b, c) -> torch.Tensor:
    """The point ``u a + v b + w c`` for weights (..., 3)."""
    return bary[..., 0:1] * a + bary[..., 1:2] * b + bary[..., 2:3] * c


def closest_on_segments(
    p1: torch.Tensor, q1: torch.Tensor, p2: torch.Tensor, q2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Parameters s, t in [0, 1] (...,) of the nearest points ``p1 + s (q1 - p1)`` and
    ``p2 + t (q2 - p2)`` of two segments (Ericson's clamped solution; degenerate segments are
    points)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    c, b = _dot(d1, r), _dot(d1, d2)
    tiny = torch.finfo(a.dtype).eps * (a + e).clamp_min(torch.finfo(a.dtype).tiny)
    den = a * e - b * b
    s = torch.where(den > tiny * (a + e), _safe_div(b * f - c * e, den), torch.zeros_like(a))
    s = s.clamp(0, 1)
    t = _safe_div(b * s + f, e)
    s = torch.where(t < 0, _safe_div(-c, a).clamp(0, 1), s)
    s = torch.where(t > 1, _safe_div(b - c, a).clamp(0, 1), s)
    t = t.clamp(0, 1)
    # degenerate segments: a point against a segment, or two points
    point1, point2 = a <= tiny, e <= tiny
    s = torch.where(point1, torch.zeros_like(s), s)
    t = torch.where(point1 & ~point2, _safe_div(f, e).clamp(0, 1), t)
    s = torch.where(point2 & ~point1, _safe_div(-c, a).clamp(0, 1), s)
    t = torch.where(point2, torch.zeros_like(t), t)
    return s, t


def triangle_separation(ta: torch.Tensor, tb: torch.Tensor) -> torch.Tensor:
    """Separating-axis lower bound of the distance between triangles ta, tb (..., 3, 3) (rows
    are vertices) -> (...,).

    The largest gap between the two triangles' projections over the 17 candidate axes (both
    normals, the 9 edge-edge cross products, and each triangle's 3 in-plane edge normals, which
    cover coplanar pairs), each normalised. Any such gap bounds the distance from below; it is
    positive exactly when the axis separates the triangles. Degenerate axes are skipped, which
    can only make the bound smaller.
    """
    ea = ta.roll(-1, -2) - ta  # (..., 3, 3) edges
    eb = tb.roll(-1, -2) - tb
    na = torch.linalg.cross(ea[..., 0, :], ea[..., 1, :])
    nb = torch.linalg.cross(eb[..., 0, :], eb[..., 1, :])
    cross = torch.linalg.cross(ea.unsqueeze(-2), eb.unsqueeze(-3)).flatten(-3, -2)  # (..., 9, 3)
    in_a = torch.linalg.cross(na.unsqueeze(-2).expand_as(ea), ea)
    in_b = torch.linalg.cross(nb.unsqueeze(-2).expand_as(eb), eb)
    axes = torch.cat([na.unsqueeze(-2), nb.unsqueeze(-2), cross, in_a, in_b], -2)  # (..., 17, 3)
    pa = axes @ ta.transpose(-1, -2)  # (..., 17, 3) projections of the vertices
    pb = axes @ tb.transpose(-1, -2)
    gap = torch.maximum(pb.amin(-1) - pa.amax(-1), pa.amin(-1) - pb.amax(-1))
    norm2 = _dot(axes, axes)
    scale = torch.maximum(_dot(ea, ea).amax(-1), _dot(eb, eb).amax(-1))
    ok = norm2 > 1e-12 * scale.unsqueeze(-1) * scale.unsqueeze(-1)
    gap = torch.where(ok, gap / torch.where(ok, norm2, torch.ones_like(norm2)).sqrt(), -torch.inf)
    return gap.amax(-1)


def plane_separation(ta: torch.Tensor, tb: torch.Tensor) -> torch.Tensor:
    """The two normal axes' part of :func:`triangle_separation` (a cheaper, smaller lower bound
    of the distance): the larger gap of the triangles' projections on either normal."""
    gaps = []
    for s, o in ((ta, tb), (tb, ta)):
        n = torch.linalg.cross(s[..., 1, :] - s[..., 0, :], s[..., 2, :] - s[..., 0, :])
        ps = (s @ n.unsqueeze(-1)).squeeze(-1)
        po = (o @ n.unsqueeze(-1)).squeeze(-1)
        gap = torch.maximum(po.amin(-1) - ps.amax(-1), ps.amin(-1) - po.amax(-1))
        norm2 = _dot(n, n)
        ok = norm2 > 0
        gaps.append(torch.where(ok, gap / torch.where(ok, norm2, 1.0).sqrt(), -torch.inf))
    return torch.maximum(gaps[0], gaps[1])


def triangle_distance(
    ta: torch.Tensor, tb: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Distance between triangles ta, tb (..., 3, 3) as if disjoint, with closest points.

    The smallest of the 6 vertex-triangle and 9 edge-edge distances: the exact distance of two
    disjoint triangles (for intersecting ones it may be positive: test
    :func:`triangle_separation` first). Returns distance (...,), barycentric weights on ta and
    on tb (..., 3) of a closest pair.
    """
    eye = torch.eye(3, dtype=ta.dtype, device=ta.device)
    a0, a1, a2 = ta.unbind(-2)
    b0, b1, b2 = tb.unbind(-2)
    # vertices of a against b, of b against a: (..., 3) candidates each
    wb = closest_on_triangle(ta, b0.unsqueeze(-2), b1.unsqueeze(-2), b2.unsqueeze(-2))
    pb = barycentric_point(wb, b0.unsqueeze(-2), b1.unsqueeze(-2), b2.unsqueeze(-2))
    d_ab = (ta - pb).norm(dim=-1)
    wa = closest_on_triangle(tb, a0.unsqueeze(-2), a1.unsqueeze(-2), a2.unsqueeze(-2))
    pa = barycentric_point(wa, a0.unsqueeze(-2), a1.unsqueeze(-2), a2.unsqueeze(-2))
    d_ba = (tb - pa).norm(dim=-1)
    # edges i -> i + 1 of a against edges j -> j + 1 of b: (..., 3, 3)
    sa, ea = ta.unsqueeze(-2), ta.roll(-1, -2).unsqueeze(-2)
    sb, eb = tb.unsqueeze(-3), tb.roll(-1, -2).unsqueeze(-3)
    s, t = closest_on_segments(sa, ea, sb, eb)
    xa = sa + s.unsqueeze(-1) * (ea - sa)
    xb = sb + t.unsqueeze(-1) * (eb - sb)
    d_ee = (xa - xb).norm(dim=-1).flatten(-2)
    dist = torch.cat([d_ab, d_ba, d_ee], -1)  # (..., 15)
    best = dist.argmin(-1, keepdim=True)
    # weights of every candidate on each triangle, then the best one's
    one_hot = eye.expand(*ta.shape[:-2], 3, 3)
    nxt = eye.roll(-1, 0)  # weights of vertex i + 1 (row i)
    edge_a = eye.unsqueeze(-2) * (1 - s).unsqueeze(-1) + nxt.unsqueeze(-2) * s.unsqueeze(-1)
    edge_b = eye.unsqueeze(-3) * (1 - t).unsqueeze(-1) + nxt.unsqueeze(-3) * t.unsqueeze(-1)
    cand_a = torch.cat([one_hot, wa, edge_a.flatten(-3, -2)], -2)  # (..., 15, 3)
    cand_b = torch.cat([wb, one_hot, edge_b.flatten(-3, -2)], -2)
    index = best.unsqueeze(-1).expand(*best.shape, 3)
    return (
        dist.gather(-1, best).squeeze(-1),
        cand_a.gather(-2, index).squeeze(-2),
        cand_b.gather(-2, index).squeeze(-2),
    )


def _segment_point_2d(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Distance in the xy plane from the origin to segments ``p``-``q`` (..., 3) (z ignored)."""
    p2, d2 = p[..., :2], (q - p)[..., :2]
    t = _safe_div(-_dot(p2, d2), _dot(d2, d2)).clamp(0, 1)
    return (p2 + t.unsqueeze(-1) * d2).norm(dim=-1)


def triangle_box_separation(tri: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """Separating-axis lower bound of the distance from triangles (..., 3, 3) to boxes
    ``|x_i| <= half_i`` in the box frame -> (...,); positive exactly when an axis separates them.

    Axes: the 3 box axes, the triangle's normal and the 9 cross products of box axes and
    triangle edges (Akenine-Moller's set), each gap normalised; degenerate axes are skipped,
    which can only make the bound smaller.
    """
    edges = tri.roll(-1, -2) - tri  # (..., 3, 3)
    normal = torch.linalg.cross(edges[..., 0, :], edges[..., 1, :])
    eye = torch.eye(3, dtype=tri.dtype, device=tri.device)
    shape = (*tri.shape[:-2], 3, 3, 3)
    cross = torch.linalg.cross(eye[:, None, :].expand(shape), edges.unsqueeze(-3).expand(shape))
    cross = cross.flatten(-3, -2)  # (..., 9, 3): box axis i x triangle edge j
    axes = torch.cat([eye.expand(*tri.shape[:-2], 3, 3), normal.unsqueeze(-2), cross], -2)
    proj = axes @ tri.transpose(-1, -2)  # (..., 13, 3)
    reach = (axes.abs() * half.unsqueeze(-2)).sum(-1)  # the box's half width along each axis
    gap = torch.maximum(proj.amin(-1) - reach, -reach - proj.amax(-1))
    norm2 = _dot(axes, axes)
    scale = _dot(edges, edges).amax(-1, keepdim=True)
    ok = norm2 > 1e-12 * torch.maximum(scale, torch.ones_like(scale)) * scale
    ok[..., :3] = True
    gap = torch.where(ok, gap / torch.where(ok, norm2, torch.ones_like(norm2)).sqrt(), -torch.inf)
    return gap.amax(-1)


def triangle_cylinder_intersects(
    tri: torch.Tensor, radius: torch.Tensor, half_height: torch.Tensor
) -> torch.Tensor:
    """Whether triangles (..., 3, 3) meet solid cylinders ``x^2 + y^2 <= r^2, |z| <= h`` in the
    cylinder frame -> (...,) bool, exactly.

    The part P of the triangle inside the slab ``|z| <= h`` meets the cylinder exactly when its
    projection on the xy plane meets the disc: when the axis crosses P, or when one of P's
    boundary segments (the triangle's edges clipped to the slab, and the cuts of the planes
    ``z = +-h``, among the segments between the edges' crossings) passes within r of the axis.
    """
    z = tri[..., 2]  # (..., 3)
    h = half_height.unsqueeze(-1)
    start, end = tri, tri.roll(-1, -2)
    dz = end[..., 2] - start[..., 2]
    # each edge's parameter range inside the slab
    t_hi = _safe_div(h - z, dz)
    t_lo = _safe_div(-h - z, dz)
    flat = dz == 0
    t0 = torch.where(flat, torch.zeros_like(z), torch.minimum(t_lo, t_hi))
    t1 = torch.where(flat, torch.ones_like(z), torch.maximum(t_lo, t_hi))
    valid = torch.where(flat, z.abs() <= h, (t0 <= 1) & (t1 >= 0))
    t0, t1 = t0.clamp(0, 1), t1.clamp(0, 1)
    d = end - start
    p0 = start + t0.unsqueeze(-1) * d
    p1 = start + t1.unsqueeze(-1) * d
    r = radius.unsqueeze(-1)
    hit = (valid & (_segment_point_2d(p0, p1) <= r)).any(-1)
    # cuts of the planes z = +h and z = -h: segments between the edges' crossing points
    for level in (h, -h):
        t = _safe_div(level - z, dz)
        cross = ~flat & (t >= 0) & (t <= 1)
        x = start + t.unsqueeze(-1) * d  # (..., 3, 3) crossing of each edge
        for i, j in ((0, 1), (1, 2), (0, 2)):
            ok = cross[..., i] & cross[..., j]
            hit |= ok & (_segment_point_2d(x[..., i, :], x[..., j, :]) <= radius)
    # the axis crosses P: the origin inside the projected triangle, at a height within the slab
    a, b, c = tri.unbind(-2)
    normal = torch.linalg.cross(b - a, c - a)
    nz = normal[..., 2]
    z0 = _safe_div(_dot(normal, a), nz)
    e = [
        a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        b[..., 0] * c[..., 1] - b[..., 1] * c[..., 0],
        c[..., 0] * a[..., 1] - c[..., 1] * a[..., 0],
    ]
    inside = ((e[0] >= 0) & (e[1] >= 0) & (e[2] >= 0)) | ((e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0))
    hit |= (nz != 0) & inside & (z0.abs() <= half_height)
    return hit


def segment_triangle_distance(p: torch.Tensor, q: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """Exact distance between segments ``p``-``q`` (..., 3) and triangles (..., 3, 3) -> (...,).

    The smallest of: the endpoints against the triangle, the segment against the 3 edges, and
    the crossing of the segment with the triangle's plane against the triangle (0 when the
    segment pierces it).
    """
    a, b, c = tri.unbind(-2)
    cands = []
    for point in (p, q):
        w = closest_on_triangle(point, a, b, c)
        cands.append((barycentric_point(w, a, b, c) - point).norm(dim=-1))
    start, end = tri, tri.roll(-1, -2)
    s, t = closest_on_segments(p.unsqueeze(-2), q.unsqueeze(-2), start, end)
    xs = p.unsqueeze(-2) + s.unsqueeze(-1) * (q - p).unsqueeze(-2)
    xt = start + t.unsqueeze(-1) * (end - start)
    cands.append((xs - xt).norm(dim=-1).amin(-1))
    normal = torch.linalg.cross(b - a, c - a)
    sp, sq = _dot(normal, p - a), _dot(normal, q - a)
    crosses = (sp * sq <= 0) & (sp != sq)
    x = p + _safe_div(sp, sp - sq).clamp(0, 1).unsqueeze(-1) * (q - p)
    w = closest_on_triangle(x, a, b, c)
    pierce = (barycentric_point(w, a, b, c) - x).norm(dim=-1)
    cands.append(torch.where(crosses, pierce, torch.full_like(pierce, torch.inf)))
    return torch.stack(cands, -1).amin(-1)


def primitive_sdf(
    kind: int, p: torch.Tensor, params: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Signed distance (...,) and a unit subgradient (..., 3) of a primitive in its own frame.

    p: (..., 3) points in the primitive's frame; params (..., 3) broadcastable: BOX half
    extents; CYLINDER (radius, half height, 0) along z; CAPSULE (radius, half length, 0), the
    segment along z centred at the origin; SPHERE (radius, 0, 0). The signed distance of a
    convex set is convex, and the subgradient returned is one of it (outside: the direction from
    the nearest surface point; inside: the normal of the nearest face).
    """
    if kind == BOX:
        q = p.abs() - params
        sign = torch.where(p < 0, -1.0, 1.0).to(p.dtype)
        out = q.clamp_min(0)
        norm = out.norm(dim=-1)
        inside = q.amax(-1)
        face = torch.nn.functional.one_hot(q.argmax(-1), 3).to(p.dtype)
        grad = torch.where(
            (norm > 0).unsqueeze(-1), out / norm.clamp_min(1e-300).unsqueeze(-1), face
        )
        return norm + inside.clamp_max(0), grad * sign
    if kind == CYLINDER:
        radial = torch.hypot(p[..., 0], p[..., 1])
        q = torch.stack([radial - params[..., 0], p[..., 2].abs() - params[..., 1]], -1)
        out = q.clamp_min(0)
        norm = out.norm(dim=-1)
        # direction of the radial part (x axis on the axis itself, any unit vector serves)
        safe = radial > 0
        rx = torch.where(safe, p[..., 0] / torch.where(safe, radial, 1.0), 1.0)
        ry = torch.where(safe, p[..., 1] / torch.where(safe, radial, 1.0), 0.0)
        zs = torch.where(p[..., 2] < 0, -1.0, 1.0).to(p.dtype)
        w = torch.where(
            (norm > 0).unsqueeze(-1),
            out / norm.clamp_min(1e-300).unsqueeze(-1),
            torch.nn.functional.one_hot(q.argmax(-1), 2).to(p.dtype),
        )
        grad = torch.stack([w[..., 0] * rx, w[..., 0] * ry, w[..., 1] * zs], -1)
        return norm + q.amax(-1).clamp_max(0), grad
    if kind == CAPSULE:
        z = torch.minimum(torch.maximum(p[..., 2], -params[..., 1]), params[..., 1])
        v = torch.stack([p[..., 0], p[..., 1], p[..., 2] - z], -1)
        radius = params[..., 0]
    else:
        v, radius = p, params[..., 0]
    norm = v.norm(dim=-1)
    safe = (norm > 0).unsqueeze(-1)
    unit = torch.zeros_like(v)
    unit[..., 0] = 1.0
    grad = torch.where(safe, v / norm.clamp_min(1e-300).unsqueeze(-1), unit)
    return norm - radius, grad


def triangle_primitive_bounds(
    kind: int,
    tri: torch.Tensor,
    params: torch.Tensor,
    iterations: int,
    start: torch.Tensor | None = None,
    target: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Bounds of ``min over triangle of sdf`` for triangles (..., 3, 3) in the primitive's frame.

    Alternating projections: from a point x of the triangle, go to ``x - |f(x)| g`` (the nearest
    surface point when outside, that far deeper when inside) and project back onto the triangle,
    ``iterations`` times. Returns (lower (...,), upper (...,), barycentric weights (..., 3) of
    the best point found): ``lower <= min sdf <= upper``, both certified. ``start``: (..., 3)
    points to start from (default: the triangle point nearest the primitive's centre).
    """
    a, b, c = tri.unbind(-2)
    origin = torch.zeros_like(a) if start is None else start
    w = closest_on_triangle(origin, a, b, c)
    lower = torch.full(tri.shape[:-2], -torch.inf, dtype=tri.dtype, device=tri.device)
    upper = torch.full_like(lower, torch.inf)
    best = w
    for _ in range(iterations + 1):
        x = barycentric_point(w, a, b, c)
        f, g = primitive_sdf(kind, x, params)
        lin = (g.unsqueeze(-2) * (tri - x.unsqueeze(-2))).sum(-1).amin(-1)
        lower = torch.maximum(lower, f + lin)
        better = f < upper
        best = torch.where(better.unsqueeze(-1), w, best)
        upper = torch.minimum(upper, f)
        step = torch.where(f > target, f - target, f.abs())
        w = closest_on_triangle(x - step.unsqueeze(-1) * g, a, b, c)
    return lower, upper, best
