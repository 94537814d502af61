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
* :class:`SelfPairs` needs none: testing every self pair densely, in a cache-friendly layout,
  costs less than culling them.
"""

from __future__ import annotations

import math

import torch

__all__ = ["SelfPairs", "SphereGroups", "WorldGrid"]


class SphereGroups:
    """Spheres grouped by link into groups of at most ``group_size``, with bounding spheres.

    sphere_links: (S,) int64; spheres0: (S, 4) the robot's spheres at any one configuration
    (only distances within a link are used, and those do not depend on the configuration).
    Attributes: ``group`` (S,) group of each sphere; ``members`` (G, group_size) sphere indices,
    rows padded by repeating their first member, ``member_mask`` marking the real ones;
    ``anchor`` (G,) the sphere at each group's bounding centre; ``reach`` (G,) bounding radius.
    """

    def __init__(self, sphere_links: torch.Tensor, spheres0: torch.Tensor, group_size: int):
        device, dtype = spheres0.device, spheres0.dtype
        links = sphere_links.long().cpu()
        centres, radii = spheres0[:, :3].double().cpu(), spheres0[:, 3].double().cpu()
        groups: list[torch.Tensor] = []
        for link in torch.unique(links).tolist():  # once, at construction
            members = torch.nonzero(links == link).flatten()
            if members.numel() > group_size:
                # cut along the principal axis of the link's sphere centres
                c = centres[members] - centres[members].mean(0)
                axis = torch.linalg.svd(c, full_matrices=False).Vh[0]
                members = members[torch.argsort(c @ axis, stable=True)]
            groups.extend(torch.split(members, group_size))
        num_groups = len(groups)
        self.group = torch.empty(links.numel(), dtype=torch.long)
        members = torch.empty(num_groups, group_size, dtype=torch.long)
        mask = torch.zeros(num_groups, group_size, dtype=torch.bool)
        anchor = torch.empty(num_groups, dtype=torch.long)
        reach = torch.empty(num_groups, dtype=torch.float64)
        for g, idx in enumerate(groups):
            self.group[idx] = g
            members[g] = idx[0]
            members[g, : idx.numel()] = idx
            mask[g, : idx.numel()] = True
            c = centres[idx]
            span = (torch.cdist(c, c) + radii[idx].unsqueeze(0)).amax(1)
            best = int(torch.argmin(span))
            anchor[g] = idx[best]
            reach[g] = span[best] * (1 + 1e-6) + 1e-6  # rounding headroom
        self.group = self.group.to(device)
        self.members = members.to(device)
        self.member_mask = mask.to(device)
        self.anchor = anchor.to(device)
        self.reach = reach.to(device=device, dtype=dtype)
        self.group_size = group_size

    def to(self, device: torch.device, dtype: torch.dtype) -> SphereGroups:
        out = SphereGroups.__new__(SphereGroups)
        out.__dict__.update(self.__dict__)
        for name in ("group", "members", "member_mask", "anchor"):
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
        self._strides = torch.tensor([sy * sz, sz, 1], device=device)
        self._world_stride = sx * sy * sz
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
        coarse = world._distance(self._centres(4 * h, (sx // 4, sy // 4, sz // 4)))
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
            counts = torch.bincount(rows, minlength=num_worlds)
            width = int(counts.max())
            start = torch.cumsum(counts, 0) - counts
            slot = rows * width + (torch.arange(rows.numel(), device=rows.device) - start[rows])
            block = centres[0, :1].expand(num_worlds * width, 3).clone()
            block[slot] = centres[rows, cols]
            exact = world._distance(block.view(num_worlds, width, 3)).reshape(-1)[slot]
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
        """points: (N, 3); world_index: (N,) int64 or None (all world 0). Returns (N,)."""
        if world_index is None:
            origin, dims, base = self.origin[0], self.dims[0], None
        else:
            origin, dims = self.origin[world_index], self.dims[world_index]
            base = world_index * self._world_stride
        cell = ((points - origin) * (1.0 / self.spacing)).floor_().long()
        cell = torch.minimum(cell.clamp_min_(0), dims - 1)
        flat = cell @ self._strides
        if base is not None:
            flat += base
        return self.bound[flat]

    def to(self, device: torch.device, dtype: torch.dtype) -> WorldGrid:
        out = WorldGrid.__new__(WorldGrid)
        out.__dict__.update(self.__dict__)
        out.origin = self.origin.to(device, dtype)
        out.dims = self.dims.to(device)
        out.bound = self.bound.to(device, dtype)
        out._strides = self._strides.to(device)
        return out


class SelfPairs:
    """The robot's self-collision sphere pairs, tested densely.

    pairs: (Q, 2) int64 sphere indices. Testing every pair of every configuration is cheaper
    here than any broad phase (a few ns per pair): centres are transposed to (3, S, n) so that
    each pair's coordinates are contiguous rows, and configurations are taken in chunks that
    keep the (Q, n) temporaries in cache.
    """

    def __init__(self, pairs: torch.Tensor, device: torch.device):
        pairs = pairs.long().to(device)
        self.first = pairs[:, 0].contiguous()
        self.second = pairs[:, 1].contiguous()

    @property
    def num_pairs(self) -> int:
        return self.first.numel()

    def to(self, device: torch.device) -> SelfPairs:
        return SelfPairs(torch.stack([self.first, self.second], 1), device)

    def colliding(self, spheres: torch.Tensor, margin: float) -> torch.Tensor:
        """(N, S, 4) spheres -> (N,) bool: some pair closer than ``margin`` (surface to surface).

        Radii are taken from the first configuration: a sphere's radius does not depend on q.
        """
        n = spheres.shape[0]
        if self.num_pairs == 0 or n == 0:
            return torch.zeros(n, dtype=torch.bool, device=spheres.device)
        radii = spheres[0, :, 3]
        reach = radii[self.first] + radii[self.second] + margin
        limit = torch.where(reach >= 0, reach * reach, reach.new_tensor(-1.0)).unsqueeze(1)
        budget = _SELF_CHUNK_ELEMENTS[spheres.device.type == "cuda"]
        step = max(1, budget // self.num_pairs)
        out = []
        for i in range(0, n, step):
            centres = spheres[i : i + step, :, :3].permute(2, 1, 0).contiguous()  # (3, S, n)
            dist2 = None
            for axis in range(3):
                x = centres[axis]
                d = x.index_select(0, self.first) - x.index_select(0, self.second)
                dist2 = d * d if dist2 is None else dist2.addcmul_(d, d)
            out.append((dist2 <= limit).any(0))
        return torch.cat(out)

    def clearance(self, spheres: torch.Tensor) -> torch.Tensor:
        """(N, S, 4) -> (N,) smallest surface gap over all pairs (+inf without pairs).

        Differentiable (used by ``CollisionChecker.distance``).
        """
        if self.num_pairs == 0:
            return spheres.new_full(spheres.shape[:1], float("inf"))
        a = spheres[:, self.first]
        b = spheres[:, self.second]
        return ((a[..., :3] - b[..., :3]).norm(dim=-1) - a[..., 3] - b[..., 3]).amin(-1)


# elements of the (pairs x configurations) temporaries per chunk: cache-sized on CPU
_SELF_CHUNK_ELEMENTS = {False: 1 << 21, True: 1 << 26}
