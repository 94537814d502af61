"""Broad phases that let the exact tests run only where a collision is possible.

Exact either way: a broad phase only ever skips a test that cannot fail.

* :class:`SphereGroups`: each link's spheres cut into groups of at most ``group_size``, each
  group with a bounding sphere centred on one of its own spheres (so it moves with the link and
  needs no frame). The world check first tests group bounds, then the spheres of the groups
  that may touch something.
* :class:`WorldGrid`: a grid of lower bounds of the world's signed distance, one value per
  cell: the exact distance at the cell centre minus ``L h sqrt(3) / 2``, where ``h`` is the cell
  size and ``L`` bounds how fast the world's distance changes (1 for primitives, 3 with
  trilinear distance grids). A sphere (or group) whose cell bound exceeds its radius plus margin
  is free after one gather. Every obstacle lies ``pad`` inside the grid box and the outermost
  cells hold at most ``pad``, so a point outside the grid may use its clamped cell: its true
  distance is at least ``pad``.
* :class:`SelfPairs`: the self pairs of each link pair form a dense block, tested for the cache;
  a block is skipped for the configurations where the bounding spheres of its two sphere sets
  (centred on one of their own spheres, like the groups) are apart. On CUDA (and with bounded
  compaction) every block is tested densely instead (the skip needs a host sync per block).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from torchplan.world._geometry import exact_matmul

__all__ = ["LinkSphereGroups", "SelfPairs", "SphereGroups", "WorldGrid", "link_sphere_groups"]


class LinkSphereGroups(NamedTuple):
    """Spheres cut into groups within their links (see :func:`link_sphere_groups`)."""

    members: torch.Tensor  # (G, group_size) int64, padded with the first member
    mask: torch.Tensor  # (G, group_size) bool, True for real members
    anchor: torch.Tensor  # (G,) int64, the sphere at the group's bounding centre
    reach: torch.Tensor  # (G,) float64, bounding radius about the anchor
    group: torch.Tensor  # (S,) int64, each sphere's group


def link_sphere_groups(
    sphere_links: torch.Tensor, spheres: torch.Tensor, group_size: int
) -> LinkSphereGroups:
    """Cut each link's spheres into groups of at most ``group_size`` along the principal axis of
    their centres (spheres: (S, 4) in any configuration, or in the link frames).

    Returns, on the CPU: members (G, group_size) padded with the first member, their mask
    (G, group_size), each group's anchor sphere (G,), its reach (G,) float64 (bounding radius
    about the anchor; rigid within a link, so it holds in every configuration), and each
    sphere's group (S,).
    """
    links = sphere_links.long().cpu()
    centres = spheres[:, :3].double().cpu()
    cut: list[torch.Tensor] = []
    for link in torch.unique(links).tolist():  # once, at construction
        members = torch.nonzero(links == link).flatten()
        if members.numel() > group_size:
            c = centres[members] - centres[members].mean(0)
            axis = torch.linalg.svd(c, full_matrices=False).Vh[0]
            members = members[torch.argsort(c @ axis, stable=True)]
        cut.extend(torch.split(members, group_size))
    g = len(cut)
    members = torch.zeros(g, group_size, dtype=torch.long)
    mask = torch.zeros(g, group_size, dtype=torch.bool)
    anchor = torch.zeros(g, dtype=torch.long)
    reach = torch.zeros(g, dtype=torch.float64)
    group_of = torch.zeros(links.numel(), dtype=torch.long)
    for i, idx in enumerate(cut):
        members[i] = idx[0]
        members[i, : idx.numel()] = idx
        mask[i, : idx.numel()] = True
        group_of[idx] = i
        best, reach[i] = _bounding(spheres[idx])
        anchor[i] = idx[best]
    return LinkSphereGroups(members, mask, anchor, reach, group_of)


def probe_spheres(spheres: torch.Tensor, most: int = 8) -> torch.Tensor:
    """(S, 4) spheres at one configuration -> (K,) int64 indices of K = min(most, S // 6)
    spheres spread over the robot (farthest-point order from the largest, on the CPU).

    A configuration that collides usually does so with one of its extremes, so these are
    tested first and only the configurations they leave free test every sphere (fewer than
    12 spheres: none, the groups are cheap enough).
    """
    s = spheres.shape[0]
    k = min(most, s // 6)
    if k < 2:
        return torch.zeros(0, dtype=torch.long)
    centres, radii = spheres[:, :3].double().cpu(), spheres[:, 3].double().cpu()
    chosen = [int(radii.argmax())]
    gap = (centres - centres[chosen[0]]).norm(dim=1)
    for _ in range(k - 1):  # once, at construction
        j = int((gap + radii).argmax())
        chosen.append(j)
        gap = torch.minimum(gap, (centres - centres[j]).norm(dim=1))
    return torch.tensor(chosen, dtype=torch.long)


class SphereGroups:
    """Spheres grouped by link into groups of at most ``group_size``, with bounding spheres.

    sphere_links: (S,) int64; spheres0: (S, 4) the robot's spheres at any one configuration
    (only distances within a link are used, and those do not depend on the configuration).
    Attributes: ``group`` (S,) group of each sphere; ``members`` (G, group_size) sphere indices,
    rows padded by repeating their first member, ``member_mask`` marking the real ones;
    ``anchor`` (G,) the sphere at each group's bounding centre; ``reach`` (G,) bounding radius;
    ``probes`` (K,) a few spheres spread over the robot (see :func:`probe_spheres`).
    """

    def __init__(self, sphere_links: torch.Tensor, spheres0: torch.Tensor, group_size: int):
        device, dtype = spheres0.device, spheres0.dtype
        members, mask, anchor, reach, group = link_sphere_groups(sphere_links, spheres0, group_size)
        self.group = group.to(device)
        self.members = members.to(device)
        self.member_mask = mask.to(device)
        self.anchor = anchor.to(device)
        self.reach = reach.to(device=device, dtype=dtype)
        self.group_size = group_size
        self.probes = probe_spheres(spheres0).to(device)

    def to(self, device: torch.device, dtype: torch.dtype) -> SphereGroups:
        out = SphereGroups.__new__(SphereGroups)
        out.__dict__.update(self.__dict__)
        for name in ("group", "members", "member_mask", "anchor", "probes"):
            setattr(out, name, getattr(self, name).to(device))
        out.reach = self.reach.to(device=device, dtype=dtype)
        return out


class WorldGrid:
    """Lower bounds of ``world.distance`` on a grid of cells, for P worlds at once.

    resolution: cell size in metres, raised (for all worlds alike) until the grid fits
    ``max_cells``; pad: metres of free space kept around the obstacles inside the grid;
    far: bounds above this need not be exact (nothing tested is larger), which lets cells far
    from every obstacle take a bound from a 4x coarser pass instead of an exact distance.
    """

    def __init__(self, world, resolution: float, max_cells: int, pad: float, far: float):
        dtype, device = world.dtype, world.device
        bounds = world.bounds()  # (P, 2, 3)
        num_worlds = bounds.shape[0]
        finite = torch.isfinite(bounds).all(-1).all(-1)
        zero = torch.zeros_like(bounds[:, 0])
        lo = torch.where(finite[:, None], bounds[:, 0], zero) - pad
        hi = torch.where(finite[:, None], bounds[:, 1], zero) + pad
        extent = (hi - lo).cpu().double()
        h = float(resolution)
        while True:
            dims = torch.ceil(extent / (4 * h)).long().clamp_min(1) * 4  # whole coarse cells
            shape = dims.amax(0)
            if num_worlds * int(shape.prod()) <= max_cells:
                break
            h *= 1.1
        self.spacing = h
        self.pad = float(pad)
        self.lipschitz = 3.0 if world.has_field else 1.0
        self.origin = lo.to(dtype)  # (P, 3)
        self.dims = dims.to(device)  # (P, 3) cells per axis, each world's own
        self.shape = tuple(int(s) for s in shape)  # the common padded shape
        sx, sy, sz = self.shape
        self._float_strides = torch.tensor([[sy * sz], [sz], [1]], device=device, dtype=dtype)
        self._world_stride = sx * sy * sz
        self._zero = torch.zeros(3, device=device, dtype=dtype)
        self._top = (self.dims - 1).to(dtype)  # (P, 3) largest cell coordinate
        with torch.no_grad():
            self.bound = self._build(world, far).reshape(-1)  # (P * sx * sy * sz,)

    def _centres(self, size: float, shape) -> torch.Tensor:
        dtype, device = self.origin.dtype, self.origin.device
        axes = [(torch.arange(n, device=device, dtype=dtype) + 0.5) * size for n in shape]
        grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(1, -1, 3)
        return grid + self.origin.unsqueeze(1)  # (P, n, 3)

    def _build(self, world, far: float) -> torch.Tensor:
        num_worlds = self.origin.shape[0]
        sx, sy, sz = self.shape
        h, lip = self.spacing, self.lipschitz
        # coarse pass: cells of 4h, each bound valid for the 64 fine cells inside it
        coarse = world.packed_distance(self._centres(4 * h, (sx // 4, sy // 4, sz // 4)))
        coarse = (coarse - lip * 4 * h * math.sqrt(3) / 2).view(
            num_worlds, sx // 4, sy // 4, sz // 4
        )
        fine = coarse.repeat_interleave(4, 1).repeat_interleave(4, 2).repeat_interleave(4, 3)
        fine = fine.reshape(num_worlds, -1)
        # exact pass only where the coarse bound is small enough to matter
        near = fine <= far
        centres = self._centres(h, self.shape)
        rows, cols = torch.nonzero(near, as_tuple=True)
        if rows.numel():
            exact = world.indexed_distance(centres[rows, cols], rows)
            fine[rows, cols] = exact - lip * h * math.sqrt(3) / 2
        fine = fine.view(num_worlds, sx, sy, sz)
        # outermost cells of each world's own box hold at most pad (see the module docstring);
        # cells beyond a world's box (stacking padding) are never read
        for p in range(num_worlds):  # once per world, at construction
            nx, ny, nz = self.dims[p].tolist()
            for axis, n in ((1, nx), (2, ny), (3, nz)):
                for index in (0, n - 1):
                    face = fine[p].narrow(axis - 1, index, 1)
                    face.clamp_(max=self.pad)
        return fine

    def lower_bound(self, points: torch.Tensor, world_index: torch.Tensor | None) -> torch.Tensor:
        """points: (N, 3) (extra trailing columns are ignored); world_index: (N,) int64 or None
        (all world 0). Returns (N,)."""
        # cell coordinates in floating point (exact: cell counts are far below 2**24), clamped
        # into each world's box, combined into a flat index by one matrix-vector product
        inv_h = 1.0 / self.spacing
        origin = self.origin[0] if world_index is None else self.origin[world_index]
        top = self._top[0] if world_index is None else self._top[world_index]
        cell = (points[:, :3] - origin).mul_(inv_h)
        # a NaN point (non-finite geometry) reads cell 0 and gets bound -inf: always checked
        nan = torch.isnan(cell).any(-1)
        cell = torch.clamp(cell.nan_to_num_(0.0), self._zero, top).floor_()
        flat = exact_matmul(cell, self._float_strides).squeeze(-1).long()
        if world_index is not None:
            flat += world_index * self._world_stride
        return self.bound[flat].masked_fill_(nan, -math.inf)

    def to(self, device: torch.device, dtype: torch.dtype) -> WorldGrid:
        out = WorldGrid.__new__(WorldGrid)
        out.__dict__.update(self.__dict__)
        out.origin = self.origin.to(device, dtype)
        out.dims = self.dims.to(device)
        out.bound = self.bound.to(device, dtype)
        out._float_strides = self._float_strides.to(device, dtype)
        out._zero = self._zero.to(device, dtype)
        out._top = self._top.to(device, dtype)
        return out


class SelfPairs:
    """The robot's self-collision sphere pairs, tested in link-pair blocks.

    pairs: (Q, 2) int64 sphere indices; sphere_links: (S,) int64; spheres0: (S, 4) the spheres
    at any one configuration (radii, and distances within a link, do not depend on it). The
    pairs of each link pair form a block ``A x B`` (pairs not asked for are masked out), centres
    are transposed to (3, S, n) so that every sphere's coordinates are contiguous rows, and each
    block's squared gaps come from broadcast differences of its two row sets, accumulated in
    place (about a nanosecond per pair). On the CPU a block is first tested by the bounding
    spheres of A and of B (``anchor`` sphere and ``reach`` about it, rigid within a link), and
    only the configurations where those overlap test its pairs.
    """

    def __init__(self, pairs: torch.Tensor, sphere_links: torch.Tensor, spheres0: torch.Tensor):
        radii = spheres0[:, 3]
        device, dtype = radii.device, radii.dtype
        pairs = pairs.long().to(device)
        links = sphere_links.long().to(device)
        first, second = pairs[:, 0], pairs[:, 1]
        swap = links[first] > links[second]
        first, second = torch.where(swap, second, first), torch.where(swap, first, second)
        self.first, self.second = first.contiguous(), second.contiguous()
        self.pair_rsum = (radii[self.first] + radii[self.second]).to(dtype)  # (Q,) r_a + r_b
        self.blocks = []  # (rows of A, rows of B, radius sums (|A|, |B|, 1), pair mask)
        anchors, reaches = [], []  # bounding spheres of each block's A and B
        keys = links[first] * (int(links.max()) + 1 if links.numel() else 1) + links[second]
        for key in torch.unique(keys).tolist():  # once, at construction
            sel = keys == key
            a_rows, a_pos = torch.unique(first[sel], return_inverse=True)
            b_rows, b_pos = torch.unique(second[sel], return_inverse=True)
            mask = torch.zeros(a_rows.numel(), b_rows.numel(), 1, dtype=torch.bool, device=device)
            mask[a_pos, b_pos] = True
            rsum = (radii[a_rows][:, None] + radii[b_rows][None, :]).unsqueeze(-1)
            self.blocks.append((_rows(a_rows), _rows(b_rows), rsum.to(dtype), mask))
            for rows in (a_rows, b_rows):
                anchor, reach = _bounding(spheres0[rows])
                anchors.append(int(rows[anchor]))
                reaches.append(reach)
        self.largest = max((int(m.numel()) for *_, m in self.blocks), default=0)
        self.anchors = torch.tensor(anchors, dtype=torch.long, device=device).view(-1, 2)
        self.reach = torch.tensor(reaches, dtype=dtype, device=device).view(-1, 2).sum(1)
        self._limits: dict = {}
        self._pair_limits: dict = {}

    @property
    def num_pairs(self) -> int:
        return self.first.numel()

    def to(self, device: torch.device, dtype: torch.dtype) -> SelfPairs:
        out = SelfPairs.__new__(SelfPairs)
        out.first, out.second = self.first.to(device), self.second.to(device)
        out.pair_rsum = self.pair_rsum.to(device, dtype)
        out._pair_limits = {}
        out.blocks = [
            (_rows_to(a, device), _rows_to(b, device), r.to(device, dtype), m.to(device))
            for a, b, r, m in self.blocks
        ]
        out.largest, out._limits = self.largest, {}
        out.anchors, out.reach = self.anchors.to(device), self.reach.to(device, dtype)
        return out

    def _negative_limits(self, margin: float) -> list[torch.Tensor]:
        """Per block ``-(r_a + r_b + margin)^2`` for pairs that can touch, +1 for the others."""
        if margin not in self._limits:
            out = []
            for _, _, rsum, mask in self.blocks:
                reach = rsum + margin
                out.append(torch.where(mask & (reach >= 0), -(reach * reach), 1.0))
            self._limits = {margin: out}
        return self._limits[margin]

    def colliding(
        self,
        spheres: torch.Tensor,
        margin: float,
        rows: torch.Tensor | None = None,
        *,
        cull: bool | None = None,
    ) -> torch.Tensor:
        """(N, S, 4) spheres -> (n,) bool: some pair closer than ``margin`` (surface to surface).

        rows: (n,) int64 configurations to test (all N when None). cull: skip the blocks whose
        bounding spheres are apart (host syncs per block); None: everywhere but on CUDA.
        """
        n = spheres.shape[0] if rows is None else rows.numel()
        if self.num_pairs == 0 or n == 0:
            return torch.zeros(n, dtype=torch.bool, device=spheres.device)
        limits = self._negative_limits(margin)
        if cull is None:
            cull = spheres.device.type != "cuda"
        budget = _SELF_CHUNK_ELEMENTS[not cull]
        step = max(64, budget // max(self.largest, 1))
        reach = self.reach + margin
        reach2 = torch.where(reach >= 0, reach * reach, -1.0)[:, None]  # (blocks, 1)
        out = []
        for i in range(0, n, step):
            part = spheres[i : i + step] if rows is None else spheres[rows[i : i + step]]
            centres = part[..., :3].permute(2, 1, 0).contiguous()  # (3, S, m)
            m = centres.shape[2]
            hit = torch.zeros(m, dtype=torch.bool, device=spheres.device)
            if cull:  # (blocks, m): the bounding spheres of A and B overlap
                gap = centres[:, self.anchors[:, 0]] - centres[:, self.anchors[:, 1]]
                near = ~((gap * gap).sum(0) > reach2)  # NaN (non-finite spheres) is near
                counts = near.sum(1).tolist()
            for j, ((a_rows, b_rows, _, _), neg_limit) in enumerate(zip(self.blocks, limits)):
                xa, xb = centres[:, a_rows], centres[:, b_rows]  # (3, |A|, m), (3, |B|, m)
                cols = None
                if cull:
                    if counts[j] == 0:
                        continue
                    if counts[j] < m:
                        cols = near[j].nonzero().squeeze(1)
                        xa, xb = xa[:, :, cols], xb[:, :, cols]
                d = xa[0].unsqueeze(1) - xb[0].unsqueeze(0)
                acc = torch.addcmul(neg_limit, d, d)
                for axis in (1, 2):
                    d = xa[axis].unsqueeze(1) - xb[axis].unsqueeze(0)
                    acc.addcmul_(d, d)
                low = ~(acc.view(-1, acc.shape[-1]).amin(0) > 0)  # NaN counts as a hit
                if cols is None:
                    hit |= low
                else:
                    hit[cols] |= low
            out.append(hit)
        return torch.cat(out)

    def colliding_pairs(self, spheres: torch.Tensor, margin: float) -> torch.Tensor:
        """The same verdicts as :meth:`colliding`, every pair of every configuration tested in
        one flat (pairs, configurations) block: a dozen kernels whatever the link pairs, no
        host sync. (N, S, 4) -> (N,) bool."""
        n = spheres.shape[0]
        if self.num_pairs == 0 or n == 0:
            return torch.zeros(n, dtype=torch.bool, device=spheres.device)
        if margin not in self._pair_limits:
            reach = self.pair_rsum + margin
            limit = torch.where(reach >= 0, -(reach * reach), 1.0)
            self._pair_limits = {margin: limit[:, None]}  # (Q, 1)
        neg_limit = self._pair_limits[margin]
        step = max(64, _SELF_CHUNK_ELEMENTS[True] // self.num_pairs)
        out = []
        for i in range(0, n, step):
            centres = spheres[i : i + step, :, :3].permute(2, 1, 0).contiguous()  # (3, S, m)
            xa = centres.index_select(1, self.first)  # (3, Q, m)
            xb = centres.index_select(1, self.second)
            d = xa[0] - xb[0]
            acc = torch.addcmul(neg_limit, d, d)
            for axis in (1, 2):
                d = xa[axis] - xb[axis]
                acc.addcmul_(d, d)
            out.append(~(acc.amin(0) > 0))  # NaN counts as a hit
        return out[0] if len(out) == 1 else torch.cat(out)

    def clearance(self, spheres: torch.Tensor) -> torch.Tensor:
        """(N, S, 4) -> (N,) smallest surface gap over all pairs (+inf without pairs).

        Differentiable (used by ``CollisionChecker.distance``).
        """
        if self.num_pairs == 0:
            return spheres.new_full(spheres.shape[:1], float("inf"))
        a = spheres[:, self.first]
        b = spheres[:, self.second]
        return ((a[..., :3] - b[..., :3]).norm(dim=-1) - a[..., 3] - b[..., 3]).amin(-1)


def _bounding(spheres: torch.Tensor) -> tuple[int, float]:
    """(n, 4) spheres of one rigid link -> (anchor, reach): the member whose centre gives the
    smallest bounding sphere of them all, and that sphere's radius (with rounding headroom)."""
    c, r = spheres[:, :3].double().cpu(), spheres[:, 3].double().cpu()
    span = (torch.cdist(c, c) + r[None]).amax(1)
    best = int(torch.argmin(span))
    return best, float(span[best]) * (1 + 1e-6) + 1e-6


def _rows(index: torch.Tensor) -> slice | torch.Tensor:
    """A slice when the sorted indices are consecutive (a view, no copy), else the indices."""
    lo, hi = int(index[0]), int(index[-1]) + 1
    return slice(lo, hi) if hi - lo == index.numel() else index


def _rows_to(rows: slice | torch.Tensor, device: torch.device):
    return rows if isinstance(rows, slice) else rows.to(device)


# elements of the largest block's (|A|, |B|, configurations) temporaries per chunk: about a
# megabyte when culled (the CPU), so they stay in cache; large when dense (CUDA), for occupancy
_SELF_CHUNK_ELEMENTS = {False: 1 << 20, True: 1 << 26}
