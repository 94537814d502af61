"""Batched collision checking of a sphere-approximated robot against a world.

A configuration is valid when it is within the joint limits (continuous joints have none), every
robot sphere clears the world by more than ``margin``, and, with ``self_collision``, every
self-collision sphere pair is more than ``margin`` apart (surface to surface). Motions are
checked by sampling each edge at a C-space resolution.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch

from torchplan._segments import segments
from torchplan.collision._broadphase import SelfPairs, SphereGroups, WorldGrid
from torchplan.collision._narrow import NarrowPhase, narrow_phase
from torchplan.errors import (
    DeviceError,
    DTypeError,
    InputError,
    ShapeError,
    check_finite,
    check_positive_int,
    check_tensor,
    describe,
)
from torchplan.world import World

__all__ = ["CheckerConfig", "CollisionChecker", "MotionCheck"]

# elements of the dense temporaries per chunk of CollisionChecker.distance
_DISTANCE_CHUNK_ELEMENTS = 1 << 23

_COMPACTIONS = ("auto", "staged", "bounded")
# bounded compaction: buffer of at least this many spheres, and this many times the share of
# spheres the grid left to test in the last call (headroom against overflow)
# probe spheres first where at least this share of the last block's configurations collided
# with the world (below it the probes cost more than they save)
_PROBE_SHARE = 0.4
_MIN_CAPACITY = 1024
_CAPACITY_HEADROOM = 2.0

_ROBOT_ATTRS = ("dof", "lower", "upper", "continuous", "spheres", "sphere_links")

# Order in which motion checking visits the states of an edge, by index modulo 8: every 8th
# state first, then the midpoints between those, and so on, so that colliding edges are found
# (and dropped) after checking few of their states.
_ROUND_ORDER = (0, 4, 2, 6, 1, 5, 3, 7)


@dataclass(frozen=True)
class CheckerConfig:
    """How a :class:`CollisionChecker` trades memory and set-up time for speed.

    Attributes:
        chunk_size: configurations checked per batch (>= 1); bounds temporary memory, roughly
            ``chunk_size * spheres * 100`` bytes.
        broadphase: skip exact tests for spheres whose cell of the world's lower-bound grid
            clears them (see ``_broadphase``). Exact either way; only speed changes.
        broadphase_min_spheres: the grid is built (once, typically 0.1-0.5 s) by the first call
            that checks at least this many spheres at once (>= 1), or once smaller calls have
            checked 16 times as many in all; until then spheres are tested exactly, which is
            cheaper than building the grid for a few of them.
        cull_resolution: cell size of that grid in metres (> 0); coarser cells are cheaper to
            build and clear fewer spheres.
        cull_max_cells: most cells for the grid over all stacked worlds (1 to 2**24); the cell
            size grows until the grid fits.
        cull_padding: free space (metres, > 0) the grid keeps around the obstacles beyond the
            largest sphere group's radius and the margin.
        group_size: most spheres per bounding group of a link (>= 1), see ``_broadphase``.
        exact: the mesh narrow phase behind the spheres (see ``_narrow``): configurations the
            spheres reject are decided again, exactly, from the link meshes. ``"auto"``: on when
            the robot's collision meshes are known (``Robot.from_urdf`` with mesh or primitive
            collision geometry, or ``collision_meshes=`` given to the checker), else the spheres
            decide alone; ``"always"``: on, an error without meshes; ``"never"``: spheres only.
        exact_spacing: metres (> 0), the sub-triangle edge of the proof that the spheres cover
            the meshes (smaller proves a tighter coverage, once per robot, slower).
        exact_iterations: alternating projections per triangle where an exact test needs them
            (>= 1): bounds on mesh distances, and positive margins against boxes and cylinders;
            ten times as many for ``distance(q, exact=True)``.
        exact_band: metres (> 0): ``distance(q, exact=True)`` replaces the spheres' clearance by
            the meshes' where the spheres come within this of contact.
        compaction: how the spheres the grid does not clear are gathered for exact tests;
            results are identical either way. ``"staged"``: after each broad-phase stage
            (link groups, then spheres), with the self-pair blocks culled per configuration;
            a host sync per stage and block, the fastest on the CPU. ``"bounded"``: one stage,
            compacted into a buffer sized from the counts of earlier chunks, self pairs tested
            densely; one host sync per call reads the counts (a chunk that overflowed its
            buffer is redone), the way for CUDA. ``"auto"``: bounded on CUDA, else staged.
        compile: run each bounded chunk through ``torch.compile`` (bounded compaction only):
            fewer, fused kernels on a GPU, after a compilation of tens of seconds per chunk
            shape.
    """

    chunk_size: int = 32_768
    broadphase: bool = True
    broadphase_min_spheres: int = 65_536
    cull_resolution: float = 0.02
    cull_max_cells: int = 4_000_000
    cull_padding: float = 0.05
    group_size: int = 4
    exact: str = "never"
    exact_spacing: float = 0.002
    exact_iterations: int = 24
    exact_band: float = 0.02
    compaction: str = "auto"
    compile: bool = False


def _capacity(share: float, spheres: int) -> int:
    """Compaction buffer for a chunk of ``spheres`` spheres: a power of two (few distinct
    shapes for ``torch.compile``) with headroom over the expected share, at most all."""
    want = max(_MIN_CAPACITY, math.ceil(_CAPACITY_HEADROOM * share * spheres))
    return min(spheres, 1 << (want - 1).bit_length())


class MotionCheck(NamedTuple):
    """Result of :meth:`CollisionChecker.check_motion` for E edges.

    Attributes:
        valid: (E,) bool, every sampled state of the edge is valid.
        free_fraction: (E,) float in [0, 1], the edge parameter ``t`` of the last valid state
            before the first invalid one (1 for a valid edge, 0 when ``q0`` is invalid), so
            ``q0 + free_fraction * (q1 - q0)`` (the short way for continuous joints) was checked
            free from ``q0`` on.
    """

    valid: torch.Tensor
    free_fraction: torch.Tensor


def _check_robot(robot: Any) -> None:
    missing = [a for a in _ROBOT_ATTRS if not hasattr(robot, a)]
    if missing:
        raise InputError(
            f"CollisionChecker(robot): expected a torchplan.Robot (or an object with "
            f"{', '.join(_ROBOT_ATTRS)}), got {describe(robot)} without {', '.join(missing)}"
        )


class CollisionChecker:
    """Validity, clearance and motion checks of a sphere robot in a world, batched.

    robot: a :class:`torchplan.Robot` (``spheres(q) -> (B, S, 4)``, limits, self-collision
    pairs); world: a :class:`torchplan.World`, moved to the robot's dtype (its device must
    match); margin: extra clearance in metres required from obstacles and between self pairs
    (may be negative to allow penetration); self_collision: check ``robot.self_collision_pairs``.

    With a stacked world (``World.stack``, P worlds) every method takes configurations
    (P, B, dof) and returns (P, B): row p is checked against world p.

    exact: ``"never"`` | ``"auto"`` | ``"always"`` (default ``config.exact``, ``"never"``): the
    exact mesh narrow phase behind the spheres (see :attr:`narrow_phase`). Configurations the
    spheres reject are decided again from the link meshes, through the offending spheres only:
    link against obstacle, link against link for self pairs. It only ever frees a rejected
    configuration, so it is exact when the spheres are conservative (contain the meshes, as
    ``Robot.builtin`` and fitted spheres do) and keeps the misses of spheres that are not.
    Box, cylinder, capsule and ball obstacles are decided exactly; a world with a distance grid
    (meshes or points) keeps the spheres' verdict. collision_meshes: ``{link name: trimesh}`` in
    the link frames, or a folder of ``<link>.obj``/``.stl`` files, for robots that ship spheres
    only; by default the robot's own ``collision_meshes``. Motion checks decide their states
    the same way. Planners take starts, goals and milestones from :meth:`is_valid`, so they
    accept what the meshes free; their motions are certified from the spheres' clearances,
    though, and a state inside the spheres' collision starts no certified motion: a query with
    such a start or goal ends ``NOT_CONNECTED``, never with an uncertified path.
    """

    def __init__(
        self,
        robot: Any,
        world: World,
        margin: float = 0.0,
        self_collision: bool = True,
        *,
        config: CheckerConfig | None = None,
        exact: str | None = None,
        collision_meshes: Any = None,
    ) -> None:
        _check_robot(robot)
        if not isinstance(world, World):
            raise InputError(
                f"CollisionChecker(world): expected a torchplan.World, got {describe(world)}"
            )
        if (
            isinstance(margin, bool)
            or not isinstance(margin, (int, float))
            or not math.isfinite(margin)
        ):
            raise InputError(
                f"CollisionChecker(margin): expected a finite number of metres, got {margin!r}"
            )
        config = config or CheckerConfig()
        if not isinstance(config, CheckerConfig):
            raise InputError(
                f"CollisionChecker(config): expected a CheckerConfig, got {describe(config)}"
            )
        check_positive_int(config.chunk_size, "CheckerConfig(chunk_size)")
        check_positive_int(config.cull_max_cells, "CheckerConfig(cull_max_cells)", upper=1 << 24)
        check_positive_int(config.group_size, "CheckerConfig(group_size)")
        check_positive_int(config.broadphase_min_spheres, "CheckerConfig(broadphase_min_spheres)")
        check_positive_int(config.exact_iterations, "CheckerConfig(exact_iterations)")
        for name in ("cull_resolution", "cull_padding", "exact_spacing", "exact_band"):
            v = getattr(config, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise InputError(f"CheckerConfig({name}): expected a positive number, got {v!r}")
        if config.compaction not in _COMPACTIONS:
            raise InputError(
                f"CheckerConfig(compaction): expected one of {', '.join(_COMPACTIONS)}, got "
                f"{config.compaction!r}"
            )
        if not isinstance(config.compile, bool):
            raise InputError(f"CheckerConfig(compile): expected a bool, got {config.compile!r}")
        lower = robot.lower
        device, dtype = lower.device, lower.dtype
        if world.device != device:
            raise DeviceError(
                f"CollisionChecker: the robot is on {device} but the world on {world.device}; "
                "move one with .to(device)"
            )
        self.robot = robot
        self.world = world.to(dtype=dtype)
        self.margin = float(margin)
        self.self_collision = bool(self_collision)
        self.config = config
        self._device, self._dtype = device, dtype
        self._dof = int(robot.dof)
        self._limited = ~robot.continuous.to(device=device, dtype=torch.bool)
        self._lower = lower
        self._upper = robot.upper.to(device=device, dtype=dtype)
        pairs = getattr(robot, "self_collision_pairs", None)
        if pairs is None or not self.self_collision:
            pairs = torch.zeros(0, 2, dtype=torch.long, device=device)
        # validated configurations need no second check (and NaN sync) inside the robot
        try:
            self._takes_check = "check" in inspect.signature(robot.spheres).parameters
        except (TypeError, ValueError):  # pragma: no cover - builtins without a signature
            self._takes_check = False
        mid = torch.where(self._limited, (self._lower + self._upper) / 2, torch.zeros_like(lower))
        with torch.no_grad():
            spheres0 = self._spheres(mid.unsqueeze(0))[0]
        self._num_spheres = spheres0.shape[0]
        self._groups = SphereGroups(robot.sphere_links.to(device), spheres0, config.group_size)
        self._self = SelfPairs(pairs, robot.sphere_links, spheres0)
        self._grid = None  # built on the first large enough batch, see _world_grid
        self._checked_spheres = 0
        self._num_obstacles = sum(int(v.max()) for v in self.world.counts.values())
        # exact meshes behind the spheres; ``exact`` overrides config.exact
        self._narrow = narrow_phase(
            robot, self.world, self.margin, pairs, config, exact, collision_meshes
        )
        self._world_hit_share: float | None = None  # configurations colliding, last block
        self._need_share: float | None = None  # spheres the grid left to test, last call
        self._compiled = None

    def _world_grid(self, num_spheres: int) -> WorldGrid | None:
        """The world's lower-bound grid, built once a batch of ``num_spheres`` makes it pay."""
        config = self.config
        if self._grid is not None or not config.broadphase or self.world.is_empty:
            return self._grid
        self._checked_spheres += num_spheres
        small = num_spheres < config.broadphase_min_spheres
        if small and self._checked_spheres < 16 * config.broadphase_min_spheres:
            return None
        reach = float(self._groups.reach.max()) if self._groups.reach.numel() else 0.0
        far = reach + max(self.margin, 0.0)
        self._grid = WorldGrid(
            self.world,
            config.cull_resolution,
            config.cull_max_cells,
            pad=config.cull_padding + far,
            far=far,
        )
        return self._grid

    def _spheres(self, q: torch.Tensor) -> torch.Tensor:
        """The robot's spheres (N, S, 4) for validated configurations (N, dof)."""
        if self._takes_check:
            return self.robot.spheres(q, check=False)
        return self.robot.spheres(q)

    # ------------------------------------------------------------------ basics
    @property
    def device(self) -> torch.device:
        return self._device

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    @property
    def narrow_phase(self) -> NarrowPhase | None:
        """The exact mesh narrow phase behind the spheres, or None when they decide alone."""
        return self._narrow

    @property
    def batch_size(self) -> int | None:
        """P when checking against a stacked world, else None."""
        return self.world.batch_size

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None):
        """A copy with the robot and the world on ``device`` and/or in ``dtype``."""
        device = torch.device(device) if device is not None else self._device
        dtype = dtype or self._dtype
        if device == self._device and dtype == self._dtype:
            return self
        out = CollisionChecker.__new__(CollisionChecker)
        out.__dict__.update(self.__dict__)
        out.robot = self.robot.to(device=device, dtype=dtype)
        out.world = self.world.to(device=device, dtype=dtype)
        out._device, out._dtype = device, dtype
        out._limited = self._limited.to(device)
        out._lower = self._lower.to(device, dtype)
        out._upper = self._upper.to(device, dtype)
        out._grid = None if self._grid is None else self._grid.to(device, dtype)
        out._self = self._self.to(device, dtype)
        out._groups = self._groups.to(device, dtype)
        out._narrow = None if self._narrow is None else self._narrow.to(device, dtype)
        out._compiled = None
        return out

    def __repr__(self) -> str:
        return (
            f"CollisionChecker(dof={self._dof}, spheres={self._num_spheres}, "
            f"self_pairs={self._self.num_pairs}, margin={self.margin}, world={self.world})"
        )

    def _check_q(self, q: Any, name: str) -> torch.Tensor:
        """Validate configurations: (B, dof), or (P, B, dof) with a stacked world."""
        lead = "B" if self.batch_size is None else self.batch_size
        shape = ("B", self._dof) if self.batch_size is None else (lead, "B", self._dof)
        check_tensor(q, name, shape=shape, floating=True)
        if q.device != self._device:
            raise DeviceError(
                f"{name}: the checker is on {self._device}, got {describe(q)}; use .to(device)"
            )
        if q.dtype != self._dtype:
            raise DTypeError(
                f"{name}: the checker is {self._dtype}, got {describe(q)}; convert the "
                "configurations or use checker.to(dtype=...)"
            )
        return check_finite(q, name)

    def _flatten(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, dof) or (P, B, dof) -> flat (N, dof) and the world index of each row (or None)."""
        if self.batch_size is None:
            return q, None
        p, b = q.shape[:2]
        widx = torch.arange(p, device=q.device).repeat_interleave(b)
        return q.reshape(p * b, -1), widx

    # ------------------------------------------------------------------ validity
    def is_valid(self, q: torch.Tensor) -> torch.Tensor:
        """Whether each configuration is within limits and collision-free.

        q: (B, dof) (or (P, B, dof) with a stacked world), finite, the checker's dtype and
        device. Out-of-limit configurations are invalid, not errors. Returns (B,) (or (P, B))
        bool.
        """
        q = self._check_q(q, "CollisionChecker.is_valid(q)")
        flat, widx = self._flatten(q)
        return ~self._invalid(flat, widx).reshape(q.shape[:-1])

    @property
    def bounded(self) -> bool:
        """Whether checks compact by bounded buffers (``CheckerConfig.compaction``)."""
        mode = self.config.compaction
        return mode == "bounded" or (mode == "auto" and self._device.type == "cuda")

    def _invalid(self, q: torch.Tensor, widx: torch.Tensor | None) -> torch.Tensor:
        """Unchecked: (N, dof) and world indices (N,) or None -> (N,) bool invalid, chunked."""
        if self.bounded:
            return self._invalid_bounded(q, widx)
        n, step = q.shape[0], self.config.chunk_size
        if n <= step:
            return self._invalid_block(q, widx)
        parts = [
            self._invalid_block(q[i : i + step], None if widx is None else widx[i : i + step])
            for i in range(0, n, step)
        ]
        return torch.cat(parts)

    def _out_of_limits(self, q: torch.Tensor) -> torch.Tensor:
        return (((q < self._lower) | (q > self._upper)) & self._limited).any(-1)

    def _invalid_block(self, q: torch.Tensor, widx: torch.Tensor | None) -> torch.Tensor:
        bad = self._out_of_limits(q)
        if q.shape[0] == 0:
            return bad
        with torch.no_grad():
            spheres = self._spheres(q)  # (N, S, 4)
            if not self.world.is_empty:
                bad |= self._world_colliding(spheres, widx)
            if self.self_collision and self._self.num_pairs:
                # only configurations not already invalid need the (costlier) self pairs
                rows = torch.nonzero(~bad).flatten()
                bad[rows] = self._self.colliding(spheres, self.margin, rows, cull=True)
            if self._narrow is not None:
                bad = self._narrow.refine(q, spheres, bad, widx)
        return bad

    def _world_colliding(self, spheres: torch.Tensor, widx: torch.Tensor | None) -> torch.Tensor:
        """(n, S, 4) spheres -> (n,) bool: some sphere's world clearance is not above margin.

        Where the last block found most configurations colliding, the probe spheres are tested
        first, then every group of the configurations they leave free; the answer is the same
        as testing every sphere (a configuration collides as soon as one sphere does), only
        cheaper where most configurations collide (otherwise the probes are extra work).
        """
        n, s = spheres.shape[:2]
        grid = self._world_grid(n * s)
        if grid is None:
            return self._dense_world_colliding(spheres.reshape(-1, 4), widx, n, s)
        probes = self._groups.probes
        share = self._world_hit_share
        if probes.numel() == 0 or (share is not None and share < _PROBE_SHARE):
            out = self._grouped_colliding(grid, spheres, widx)
            if probes.numel():
                self._world_hit_share = float(out.sum()) / max(n, 1)
            return out
        k = probes.numel()
        points = spheres.index_select(1, probes).reshape(-1, 4)
        sphere_world = None if widx is None else widx.repeat_interleave(k)
        hit = self._spheres_colliding(grid, points, sphere_world).view(n, k).any(1)
        rows = torch.nonzero(~hit).flatten()
        self._world_hit_share = 1.0 - rows.numel() / max(n, 1)
        if rows.numel():
            rest = self._grouped_colliding(
                grid, spheres[rows], None if widx is None else widx[rows]
            )
            hit[rows] = rest
        return hit

    def _grouped_colliding(
        self, grid: WorldGrid, spheres: torch.Tensor, widx: torch.Tensor | None
    ) -> torch.Tensor:
        """(n, S, 4) -> (n,) bool, every sphere: the groups whose bounding sphere may touch
        an obstacle by the grid, then their spheres by the grid, then exactly."""
        n, s = spheres.shape[:2]
        flat = spheres.reshape(-1, 4)
        groups = self._groups
        g = groups.anchor.numel()
        anchors = spheres.index_select(1, groups.anchor).view(-1, 4)
        group_world = None if widx is None else widx.repeat_interleave(g)
        bound = grid.lower_bound(anchors, group_world).view(n, g)
        need = ~(bound > groups.reach + self.margin)
        cfg, grp = torch.nonzero(need, as_tuple=True)
        idx = (cfg.unsqueeze(1) * s + groups.members[grp])[groups.member_mask[grp]]
        sphere_world = None if widx is None else widx[idx // s]
        hit = self._spheres_colliding(grid, flat[idx], sphere_world)
        out = torch.zeros(n, dtype=torch.bool, device=spheres.device)
        out[idx[hit] // s] = True
        return out

    def _spheres_colliding(
        self, grid: WorldGrid, points: torch.Tensor, widx: torch.Tensor | None
    ) -> torch.Tensor:
        """(M, 4) spheres -> (M,) bool not clear of the world by margin: the grid's lower
        bound first, exact distances for the spheres it cannot clear."""
        need = ~(grid.lower_bound(points, widx) > points[:, 3] + self.margin)
        keep = torch.nonzero(need).flatten()
        near = points[keep]
        clearance = (
            self._exact_world_distance(near[:, :3], None if widx is None else widx[keep])
            - near[:, 3]
        )
        out = torch.zeros(points.shape[0], dtype=torch.bool, device=points.device)
        out[keep] = ~(clearance > self.margin)
        return out

    def _dense_world_colliding(self, flat, widx, n: int, s: int) -> torch.Tensor:
        """Every sphere tested exactly: flat (n * s, 4) -> (n,) bool."""
        sphere_world = None if widx is None else widx.repeat_interleave(s)
        clearance = self._exact_world_distance(flat[:, :3], sphere_world) - flat[:, 3]
        # NaN clearance (non-finite geometry) is a collision: test "not clear", not "touching"
        return (~(clearance > self.margin)).view(n, s).any(1)

    # ------------------------------------------------------------------ bounded compaction
    def _invalid_bounded(self, q: torch.Tensor, widx: torch.Tensor | None) -> torch.Tensor:
        """Chunks of ``chunk_size`` with no host sync each: the spheres the grid leaves are
        compacted into a buffer sized from the last call's share of them (the first chunk of
        a checker's first call, and a call of one chunk, size it exactly instead); the true
        counts are read once at the end and overflowed chunks are redone exactly."""
        n, step = q.shape[0], self.config.chunk_size
        s = self._num_spheres
        chunks = [(i, min(i + step, n)) for i in range(0, n, step)] or [(0, 0)]
        parts, counts, capacities = [], [], []
        share = self._need_share
        for lo, hi in chunks:
            w = None if widx is None else widx[lo:hi]
            grid = self._world_grid((hi - lo) * s) if not self.world.is_empty else None
            capacity = None
            if grid is not None and share is not None and len(chunks) > 1:
                capacity = _capacity(share, (hi - lo) * s)
            bad, count = self._chunk_fn()(q[lo:hi], w, grid, capacity)
            if capacity is None and grid is not None and hi > lo:
                share = count / ((hi - lo) * s)  # an exact compaction's count is on the host
            parts.append(bad)
            counts.append(count)
            capacities.append(capacity)
        bounded = [j for j, c in enumerate(capacities) if c is not None]
        if bounded:
            seen = torch.stack([counts[j] for j in bounded]).tolist()  # the call's one read
            shares = []
            for j, got in zip(bounded, seen):
                lo, hi = chunks[j]
                shares.append(got / ((hi - lo) * s))
                if got > capacities[j]:  # overflowed: redo with an exact compaction
                    w = None if widx is None else widx[lo:hi]
                    parts[j], _ = self._chunk_fn()(q[lo:hi], w, self._grid, None)
            share = max(shares)
        self._need_share = share
        bad = parts[0] if len(parts) == 1 else torch.cat(parts)
        if self._narrow is not None:  # the meshes decide the rejected rows again
            rows = torch.nonzero(bad).flatten()
            if rows.numel():
                sub = q[rows]
                with torch.no_grad():
                    again = self._narrow.refine(
                        sub, self._spheres(sub), bad[rows], None if widx is None else widx[rows]
                    )
                bad = bad.clone()
                bad[rows] = again
        return bad

    def _chunk_fn(self):
        if not self.config.compile:
            return self._bounded_chunk
        if self._compiled is None:
            self._compiled = torch.compile(self._bounded_chunk, dynamic=False)
        return self._compiled

    def _bounded_chunk(
        self,
        q: torch.Tensor,
        widx: torch.Tensor | None,
        grid: WorldGrid | None,
        capacity: int | None,
    ) -> tuple[torch.Tensor, torch.Tensor | int]:
        """(n, dof) -> (n,) bool invalid and the count of spheres the grid left to test.

        ``capacity``: the compaction buffer's size; the count is then a 0-d device tensor.
        None: the compaction is sized exactly (one host sync) and the count is an int.
        """
        bad = self._out_of_limits(q)
        count = 0
        if q.shape[0] == 0:
            return bad, count
        with torch.no_grad():
            spheres = self._spheres(q)
            n, s = spheres.shape[:2]
            flat = spheres.reshape(-1, 4)
            if self.self_collision and self._self.num_pairs:
                bad = bad | self._self.colliding_pairs(spheres, self.margin)
            if self.world.is_empty:
                return bad, count
            if grid is None:
                return bad | self._dense_world_colliding(flat, widx, n, s), count
            sphere_world = None if widx is None else widx.repeat_interleave(s)
            need = ~(grid.lower_bound(flat, sphere_world) > flat[:, 3] + self.margin)
            if capacity is None:
                idx = torch.nonzero(need).flatten()
                count = idx.numel()
            else:  # padding slots point one past the last sphere
                idx = torch.nonzero_static(need, size=capacity, fill_value=n * s).flatten()
                count = need.sum()
            row = idx.clamp(max=n * s - 1)
            points = flat[row]
            w = None if widx is None else sphere_world[row]
            clearance = self._exact_world_distance(points[:, :3], w) - points[:, 3]
            hit = torch.zeros(n * s + 1, dtype=torch.bool, device=q.device)
            hit[idx] = ~(clearance > self.margin)
            return bad | hit[:-1].view(n, s).any(1), count

    def _exact_world_distance(
        self, points: torch.Tensor, widx: torch.Tensor | None
    ) -> torch.Tensor:
        """points (M, 3) each with its world -> (M,) exact world distances."""
        if widx is None:
            return self.world.packed_distance(points.unsqueeze(0))[0]
        return self.world.indexed_distance(points, widx)

    # ------------------------------------------------------------------ clearance
    def distance(self, q: torch.Tensor, exact: bool = False) -> torch.Tensor:
        """Signed clearance of each configuration, differentiable in q.

        The minimum over robot spheres of (world distance - radius) and, with self-collision,
        over self pairs of (centre distance - both radii); negative means penetration, in
        metres. Joint limits are not part of it. q: (B, dof) (or (P, B, dof)); returns (B,)
        (or (P, B)); +inf with an empty world and no self pairs. ``exact=True`` (with a narrow
        phase, see ``exact=``): where the spheres' clearance is below ``config.exact_band``, the
        link meshes' clearance instead (larger, since the spheres contain the meshes), with
        gradients through the closest points; 0 where link meshes intersect each other.
        """
        q = self._check_q(q, "CollisionChecker.distance(q)")
        if not isinstance(exact, bool):
            raise InputError(f"CollisionChecker.distance(exact): expected a bool, got {exact!r}")
        squeeze = self.batch_size is None
        q3 = q.unsqueeze(0) if squeeze else q
        # dense temporaries per configuration: spheres x obstacles and self pairs
        per_config = self._num_spheres * (self._num_obstacles + 1) + 4 * self._self.num_pairs
        step = max(1, min(self.config.chunk_size, _DISTANCE_CHUNK_ELEMENTS // max(per_config, 1)))
        parts = [self._clearance(q3[:, i : i + step]) for i in range(0, q3.shape[1], step)]
        out = torch.cat(parts, 1) if parts else q3.new_zeros(q3.shape[:2])
        # non-finite geometry gives NaN: report it as deep penetration, never as clearance
        out = torch.where(torch.isnan(out), -math.inf, out)
        if exact and self._narrow is not None:
            out = self._exact_clearance(q3, out)
        return out[0] if squeeze else out

    def _exact_clearance(self, q: torch.Tensor, spheres_clear: torch.Tensor) -> torch.Tensor:
        """(P, B) clearance with the meshes' where the spheres are within the band."""
        p, b = q.shape[:2]
        flat = spheres_clear.reshape(-1)
        rows = torch.nonzero(flat.detach() < self.config.exact_band).flatten()
        if rows.numel() == 0:
            return spheres_clear
        qf = q.reshape(p * b, -1)[rows]
        widx = None if self.batch_size is None else torch.div(rows, b, rounding_mode="floor")
        mesh = self._narrow.clearance(qf, widx, self._spheres(qf), self.config.exact_band)
        # no mesh within the band: the spheres' clearance stands (a lower bound)
        mesh = torch.where(torch.isinf(mesh), flat[rows], mesh)
        return flat.index_put((rows,), mesh.to(flat.dtype)).view(p, b)

    def _clearance(self, q: torch.Tensor) -> torch.Tensor:
        """(P, b, dof) -> (P, b), dense and differentiable."""
        p, b = q.shape[:2]
        spheres = self._spheres(q.reshape(p * b, -1))
        s = spheres.shape[1]
        out = spheres.new_full((p * b,), float("inf"))
        if not self.world.is_empty:
            d = self.world.packed_distance(spheres[..., :3].reshape(p, b * s, 3)).view(p * b, s)
            out = torch.minimum(out, (d - spheres[..., 3]).amin(-1))
        if self.self_collision:
            out = torch.minimum(out, self._self.clearance(spheres))
        return out.view(p, b)

    # ------------------------------------------------------------------ motions
    def _check_edges(self, q0, q1, resolution, name):
        q0 = self._check_q(q0, f"{name}(q0)")
        q1 = self._check_q(q1, f"{name}(q1)")
        if q0.shape != q1.shape:
            raise ShapeError(f"{name}: q0 and q1 differ in shape: {describe(q0)} vs {describe(q1)}")
        if (
            isinstance(resolution, bool)
            or not isinstance(resolution, (int, float))
            or not math.isfinite(resolution)
            or resolution <= 0
        ):
            raise InputError(f"{name}(resolution): expected a positive number, got {resolution!r}")
        a, widx = self._flatten(q0)
        b, _ = self._flatten(q1)
        delta = b - a
        wrap = ~self._limited
        if bool(wrap.any()):
            short = torch.remainder(delta + math.pi, 2 * math.pi) - math.pi
            delta = torch.where(wrap, short, delta)
        steps = torch.ceil(delta.norm(dim=-1) / resolution).clamp_min(1).long()
        return a, delta, steps, widx

    def _states(self, a, delta, steps, widx, edges, index):
        """States ``a + (index / steps) * delta`` of the given edges (flat lists)."""
        t = (index.to(a.dtype) / steps[edges].to(a.dtype)).unsqueeze(-1)
        states = a[edges] + t * delta[edges]
        return states, (None if widx is None else widx[edges])

    def is_motion_valid(
        self, q0: torch.Tensor, q1: torch.Tensor, resolution: float = 0.05
    ) -> torch.Tensor:
        """Whether each straight edge ``q0 -> q1`` is valid at every sampled state.

        Each edge is sampled at ``n = ceil(|Δq| / resolution)`` equal steps (Euclidean norm in
        C-space, radians/metres; continuous joints move the short way), both ends included.
        States are checked coarse-to-fine in rounds and an edge stops being checked at its
        first invalid state. q0, q1: (E, dof) (or (P, E, dof)); returns (E,) (or (P, E)) bool.
        """
        a, delta, steps, widx = self._check_edges(q0, q1, resolution, "is_motion_valid")
        num_edges = a.shape[0]
        valid = torch.ones(num_edges, dtype=torch.bool, device=a.device)
        alive = torch.arange(num_edges, device=a.device)
        stride = len(_ROUND_ORDER)
        for residue in _ROUND_ORDER:
            if alive.numel() == 0:
                break
            # states residue, residue + stride, ... <= steps of each alive edge
            count = torch.div(steps[alive] - residue, stride, rounding_mode="floor") + 1
            count = count.clamp_min(0)
            bad_edges = self._bad_edges(a, delta, steps, widx, alive, count, residue, stride)
            valid[bad_edges] = False
            keep = torch.ones(alive.numel(), dtype=torch.bool, device=a.device)
            keep[torch.searchsorted(alive, bad_edges)] = False
            alive = alive[keep]
        return valid.reshape(q0.shape[:-1])

    def _bad_edges(self, a, delta, steps, widx, alive, count, residue, stride):
        """Edges (sorted unique ids) among ``alive`` with an invalid state in this round."""
        bad = []
        for edges, index in self._edge_chunks(alive, count, residue, stride):
            states, w = self._states(a, delta, steps, widx, edges, index)
            invalid = self._invalid(states, w)
            bad.append(edges[invalid])
        return torch.unique(torch.cat(bad)) if bad else alive[:0]

    def _edge_chunks(self, edges, count, offset, stride):
        """Yield (edge id per state, state index) for ``count`` states per edge, chunked."""
        total = int(count.sum())
        if total == 0:
            return
        owner, within = segments(count, total)
        rep = edges[owner]
        index = offset + stride * within
        step = self.config.chunk_size
        for i in range(0, total, step):
            yield rep[i : i + step], index[i : i + step]

    def check_motion(
        self, q0: torch.Tensor, q1: torch.Tensor, resolution: float = 0.05
    ) -> MotionCheck:
        """Validity of each edge and the fraction of it that is free before its first collision.

        Samples like :meth:`is_motion_valid` but checks every state (in chunks). q0, q1:
        (E, dof) (or (P, E, dof)); returns a :class:`MotionCheck` of (E,) (or (P, E)) tensors.
        """
        a, delta, steps, widx = self._check_edges(q0, q1, resolution, "check_motion")
        num_edges = a.shape[0]
        first_bad = (steps + 1).clone()
        edges = torch.arange(num_edges, device=a.device)
        for rep, index in self._edge_chunks(edges, steps + 1, 0, 1):
            states, w = self._states(a, delta, steps, widx, rep, index)
            invalid = self._invalid(states, w)
            first_bad.scatter_reduce_(0, rep[invalid], index[invalid], reduce="amin")
        valid = first_bad > steps
        frac = (first_bad - 1).clamp_min(0).to(a.dtype) / steps.to(a.dtype)
        frac = torch.where(valid, torch.ones_like(frac), frac)
        lead = q0.shape[:-1]
        return MotionCheck(valid.reshape(lead), frac.reshape(lead))
