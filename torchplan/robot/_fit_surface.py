"""Surface geometry of the sphere fitter: the inside test, the subdivision of a mesh surface
into small sub-triangles, and the certificate that bounds how far any surface point lies
outside a union of spheres.

Every routine here works in blocks sized from a byte budget, so memory is bounded by the budget,
not by the mesh; blocks never change results (each value is computed element by element).
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = [
    "certified_protrusion",
    "certify",
    "inside",
    "rows_per_block",
    "subdivision_size",
    "surface_subdivision",
    "winding_number",
]

# bytes of work memory per sub-triangle over a whole fit (corners, points, their sort, the
# certificate's blocks, the evaluation's samples), measured with tracemalloc on test meshes
BYTES_PER_SUBTRIANGLE = 400


def rows_per_block(bytes_per_row: float, budget: float, share: float = 0.05) -> int:
    """How many rows of ``bytes_per_row`` bytes fit in ``share`` of ``budget`` (at least 1)."""
    return max(1, int(share * budget // max(1.0, bytes_per_row)))


# --------------------------------------------------------------------------- inside test
def _exact_winding(pts: torch.Tensor, tri: torch.Tensor, block: int) -> torch.Tensor:
    """Sum of the signed solid angles of triangles tri (M, 3, 3) seen from pts (N, 3), / 4 pi
    (Van Oosterom and Strackee), in (points, faces) blocks of about ``block`` elements held as
    separate coordinate planes so that every operation is a flat elementwise kernel."""
    out = torch.zeros(len(pts), dtype=pts.dtype)
    if len(tri) == 0 or len(pts) == 0:
        return out
    corners = [[tri[:, k, d] for d in range(3)] for k in range(3)]  # corner k, coordinate d
    chunk = max(1, int(block // len(tri)))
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


def _face_tree(centroids: np.ndarray, leaf: int):
    """A kd-style tree over faces (median cuts of the centroids): per node, its faces and its
    two children (-1 for a leaf), parents before children."""
    faces, children = [np.arange(len(centroids))], []
    k = 0
    while k < len(faces):
        g = faces[k]
        if len(g) <= leaf:
            children.append((-1, -1))
        else:
            pts = centroids[g]
            axis = int(np.argmax(np.ptp(pts, axis=0)))
            order = np.argsort(pts[:, axis], kind="stable")
            half = len(g) // 2
            children.append((len(faces), len(faces) + 1))
            faces += [g[order[:half]], g[order[half:]]]
        k += 1
    return faces, children


def winding_number(
    points: np.ndarray,
    V: np.ndarray,
    F: np.ndarray,
    *,
    leaf: int = 16,
    beta: float = 4.0,
    budget: float = 2e9,
) -> np.ndarray:
    """Generalised winding number (N,) of points (N, 3) w.r.t. triangles V[F]: ~1 inside a
    closed, outward-oriented mesh, ~0 outside, fractional near holes.

    It needs no closed mesh: each face adds its solid angle, so a hole only lowers the number
    near itself (by the hole's solid angle) and a point well inside a mesh with small holes
    still reads near 1. Large meshes use the fast winding number's far field: a tree of face
    clusters is walked from the root; a cluster further than ``beta`` times its radius from a
    point counts as one dipole (its area-weighted normal), a nearer one is opened, and nearby
    leaves are summed exactly, face by face. float32: only the comparison with 1/2 matters.
    ``budget`` (bytes) sizes the blocks of the exact sum.
    """
    block = max(1 << 16, int(budget / 2000))  # ~25 float32 temporaries per element
    tri = torch.as_tensor(V[F], dtype=torch.float32)  # (M, 3, 3)
    pts = torch.as_tensor(np.asarray(points), dtype=torch.float32)
    if len(F) <= 4 * leaf or len(pts) == 0:
        return _exact_winding(pts, tri, block).numpy().astype(np.float64)
    tri64 = V[F]
    area_vec = 0.5 * np.cross(tri64[:, 1] - tri64[:, 0], tri64[:, 2] - tri64[:, 0])  # (M, 3)
    centroid = tri64.mean(axis=1)
    out = torch.zeros(len(pts), dtype=torch.float32)
    nodes, children = _face_tree(centroid, leaf)
    todo = {0: torch.arange(len(pts))}
    for k, group in enumerate(nodes):
        idx = todo.pop(k, None)
        if idx is None or len(idx) == 0:
            continue
        area = np.linalg.norm(area_vec[group], axis=1)
        weight = area / area.sum() if area.sum() > 0 else np.full(len(group), 1 / len(group))
        centre = (centroid[group] * weight[:, None]).sum(0)
        radius = float(np.linalg.norm(tri64[group].reshape(-1, 3) - centre, axis=1).max())
        dipole = torch.as_tensor(area_vec[group].sum(0), dtype=torch.float32)
        rel = torch.as_tensor(centre, dtype=torch.float32) - pts[idx]  # (n, 3)
        dist = rel.norm(dim=1)
        near = dist <= beta * radius
        far = ~near
        out.index_add_(0, idx[far], (rel[far] @ dipole) / (4 * math.pi * dist[far] ** 3))
        if not near.any():
            continue
        if children[k][0] < 0:
            close = idx[near]
            out.index_add_(0, close, _exact_winding(pts[close], tri[torch.as_tensor(group)], block))
        else:
            todo[children[k][0]] = todo[children[k][1]] = idx[near]
    return out.numpy().astype(np.float64)


def inside(points: np.ndarray, V: np.ndarray, F: np.ndarray, budget: float = 2e9) -> np.ndarray:
    """(N,) bool: |winding number| > 1/2 (either face orientation counts as inside)."""
    return np.abs(winding_number(points, V, F, budget=budget)) > 0.5


# --------------------------------------------------------------------------- subdivision
def _strip_layout(V: np.ndarray, F: np.ndarray, spacing: float):
    """Per face: its corners reordered as (apex c, a, b) with (a, b) the shortest edge, the
    number of strips m = ceil(longest side from c / spacing) and of pieces per strip
    n = ceil(|ab| / spacing)."""
    tri = np.asarray(V, dtype=np.float64)[np.asarray(F, dtype=np.int64)]
    edges = np.stack(
        [
            np.linalg.norm(tri[:, 1] - tri[:, 2], axis=1),  # opposite corner 0
            np.linalg.norm(tri[:, 2] - tri[:, 0], axis=1),
            np.linalg.norm(tri[:, 0] - tri[:, 1], axis=1),
        ],
        axis=1,
    )
    apex = np.argmin(edges, axis=1)  # the corner opposite the shortest edge
    f = np.arange(len(tri))
    ordered = np.stack([tri[f, apex], tri[f, (apex + 1) % 3], tri[f, (apex + 2) % 3]], axis=1)
    sides = np.maximum(edges[f, (apex + 1) % 3], edges[f, (apex + 2) % 3])
    m = np.maximum(1, np.ceil(sides / spacing)).astype(np.int64)
    n = np.maximum(1, np.ceil(edges[f, apex] / spacing)).astype(np.int64)
    return ordered, m, n


def subdivision_size(V: np.ndarray, F: np.ndarray, spacing: float) -> tuple[int, int]:
    """(points, sub-triangles) :func:`surface_subdivision` makes for this spacing, without
    making them."""
    _, m, n = _strip_layout(V, F, spacing)
    return int((1 + m * (n + 1)).sum()), int((n * (2 * m - 1)).sum())


def _strip_template(m: int, n: int):
    """Local point weights (G, 3) on (c, a, b) and, per quad, its corners, for one (m, n)."""
    k = np.repeat(np.arange(1, m + 1), n + 1)
    j = np.tile(np.arange(n + 1), m)
    t, u = k / m, j / n
    weights = np.concatenate([[[1.0, 0.0, 0.0]], np.stack([1 - t, t * (1 - u), t * u], 1)])

    def idx(kk, jj):
        return 1 + (kk - 1) * (n + 1) + jj

    jj = np.arange(n)
    fan = np.stack([np.zeros(n, dtype=np.int64), idx(1, jj), idx(1, jj + 1)], 1)
    kg, jg = np.meshgrid(np.arange(2, m + 1), jj, indexing="ij")
    kq, jq = kg.reshape(-1), jg.reshape(-1)
    quads = np.stack([idx(kq - 1, jq), idx(kq, jq), idx(kq, jq + 1), idx(kq - 1, jq + 1)], 1)
    return weights, fan, quads


def surface_subdivision(
    V: np.ndarray, F: np.ndarray, spacing: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut every triangle into strips across its two long sides, each strip into pieces.

    With (a, b) a face's shortest edge and c the opposite corner, the face is cut by
    m = ceil(max(|ca|, |cb|) / spacing) lines parallel to ab, each strip into
    n = ceil(|ab| / spacing) pieces (two triangles each, split along the shorter diagonal;
    one at the apex). A long thin face (CAD exports are full of them) gets O(length / spacing)
    pieces where a split into similar triangles would make O((length / spacing)^2); edges are
    at most about sqrt(2) spacing. Returns points (P, 3), sub-triangles (T, 3) indexing them,
    and the face of each point (P,); together the sub-triangles cover the whole surface
    (points on shared edges are repeated). :func:`subdivision_size` gives P and T beforehand.
    """
    ordered, m, n = _strip_layout(V, F, spacing)
    points, tris, owner, base = [], [], [], 0
    pairs, group = np.unique(np.stack([m, n], 1), axis=0, return_inverse=True)
    group = group.reshape(-1)
    for g, (mg, ng) in enumerate(pairs):
        faces = np.nonzero(group == g)[0]
        weights, fan, quads = _strip_template(int(mg), int(ng))
        pts = np.einsum("gk,fkd->fgd", weights, ordered[faces])  # (Fg, G, 3)
        G = len(weights)
        pieces = [np.broadcast_to(fan, (len(faces), *fan.shape))]
        if len(quads):
            q = pts[:, quads]  # (Fg, Q, 4, 3)
            d02 = np.linalg.norm(q[:, :, 0] - q[:, :, 2], axis=-1)
            d13 = np.linalg.norm(q[:, :, 1] - q[:, :, 3], axis=-1)
            first = (d02 <= d13)[..., None]
            qi = np.broadcast_to(quads, (len(faces), *quads.shape))
            t1 = np.where(first, qi[..., [0, 1, 2]], qi[..., [0, 1, 3]])
            t2 = np.where(first, qi[..., [0, 2, 3]], qi[..., [1, 2, 3]])
            pieces += [t1, t2]
        local = np.concatenate(pieces, axis=1)  # (Fg, n (2m - 1), 3)
        offsets = base + G * np.arange(len(faces))
        tris.append((local + offsets[:, None, None]).reshape(-1, 3))
        points.append(pts.reshape(-1, 3))
        owner.append(np.repeat(faces, G))
        base += len(faces) * G
    return np.concatenate(points), np.concatenate(tris), np.concatenate(owner)


# --------------------------------------------------------------------------- certificate
def _bounds(
    T: torch.Tensor, c: torch.Tensor, r: torch.Tensor, block: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """For sub-triangles T (n, 3, 3): an upper bound on how far any of their points lies outside
    the union of spheres (c, r), and the sphere needing the least growth to contain each.

    Two bounds, the smaller kept: (a) the farthest corner from a sphere's centre, less its
    radius (a sphere is convex); (b) the triangle's radius about its centroid g, plus g's signed
    distance to the nearest sphere. (a) is evaluated only for spheres whose signed distance to
    g is within rho of the nearest one's: no other sphere can give the least value of (a).
    """
    n = len(T)
    bound = torch.empty(n, dtype=T.dtype)
    best = torch.empty(n, dtype=torch.int64)
    K = len(c)
    for s in range(0, n, block):
        t = T[s : s + block]
        g = t.mean(dim=1)  # (b, 3)
        rho = (t - g[:, None]).norm(dim=-1).max(dim=1).values
        signed = (g[:, None] - c[None]).norm(dim=-1) - r  # (b, K)
        s_min = signed.min(dim=1).values
        bound_b = rho + s_min
        slack = 1e-12 * (1.0 + rho + s_min.abs())
        tri_idx, sph_idx = torch.nonzero(signed <= (s_min + rho + slack)[:, None], as_tuple=True)
        far = (t[tri_idx] - c[sph_idx][:, None]).norm(dim=-1).max(dim=1).values
        need = far - r[sph_idx]
        bound_a = torch.full((len(t),), math.inf, dtype=T.dtype)
        bound_a.scatter_reduce_(0, tri_idx, need, "amin")
        # the least sphere index among those reaching the minimum (a deterministic choice)
        is_min = need == bound_a[tri_idx]
        pick = torch.full((len(t),), K, dtype=torch.int64)
        pick.scatter_reduce_(0, tri_idx[is_min], sph_idx[is_min], "amin")
        bound[s : s + block] = torch.minimum(bound_a, bound_b).clamp_min(0.0)
        best[s : s + block] = pick
    return bound, best


def certify(
    corners: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    tol: float,
    levels: int = 3,
    budget: float = 2e9,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Certify sub-triangles (T, 3, 3) against spheres, splitting failures ``levels`` times.

    Returns (corners of the sub-triangles still failing (F, 3, 3), for each the sphere needing
    the least growth to contain it, their bounds (F,), the largest bound among those passing).
    """
    worst = 0.0
    c = torch.as_tensor(np.asarray(centres, dtype=np.float64))
    r = torch.as_tensor(np.asarray(radii, dtype=np.float64))
    if len(c) == 0:
        raise ValueError("certify: no spheres")
    # per row: signed distances and mask (K), and in the worst case a gathered pair per sphere
    block = rows_per_block(120.0 * len(c) + 400, budget)
    pending = torch.as_tensor(np.asarray(corners, dtype=np.float64))
    for level in range(levels + 1):
        if len(pending) == 0:
            break
        bound, best = _bounds(pending, c, r, block)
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
    corners: np.ndarray, spheres: np.ndarray, levels: int = 3, tol: float = 0.0, budget=2e9
) -> float:
    """Upper bound on the distance of any point of the sub-triangles (T, 3, 3) outside the
    union of spheres. Sub-triangles whose bound exceeds ``tol`` are split to tighten it."""
    spheres = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
    _, _, bounds, worst = certify(corners, spheres[:, :3], spheres[:, 3], tol, levels, budget)
    return max(worst, float(bounds.max())) if len(bounds) else worst
