"""The obstacle world: primitives, meshes and point clouds as batched tensors on one device."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from torchplan._rotations import quat_xyzw_to_matrix
from torchplan.errors import (
    DeviceError,
    DTypeError,
    InputError,
    ShapeError,
    check_coordinates,
    check_finite,
    check_tensor,
    describe,
)
from torchplan.world._field import MAX_FIELD_NODES, build_field, field_distance, grid_shape
from torchplan.world._geometry import (
    box_distance,
    capsule_distance,
    cylinder_distance,
    exact_matmul,
    sphere_distance,
)
from torchplan.world._mesh import MESH_BACKENDS, MeshQuery, warp_available

__all__ = ["World"]

# Stacked worlds pad every primitive kind to a common count with inert entries: zero-size shapes
# this far away (metres), so they never come near anything a robot reaches.
FAR = 1.0e4

# Packed row layouts, one row per obstacle.
_LAYOUT = {
    "cuboids": (10, "(x, y, z, qx, qy, qz, qw, size_x, size_y, size_z)"),
    "cylinders": (9, "(x, y, z, qx, qy, qz, qw, height, radius)"),
    "capsules": (7, "(x0, y0, z0, x1, y1, z1, radius)"),
    "spheres": (4, "(x, y, z, radius)"),
}
_INERT = {
    "cuboids": [FAR, FAR, FAR, 0, 0, 0, 1, 0, 0, 0],
    "cylinders": [FAR, FAR, FAR, 0, 0, 0, 1, 0, 0],
    "capsules": [FAR, FAR, FAR, FAR, FAR, FAR, 0],
    "spheres": [FAR, FAR, FAR, 0],
}
# Elements per chunk of the (points x shapes) distance blocks, to bound temporary memory.
_CHUNK_ELEMENTS = 1 << 21
MESH_MODES = ("auto", "grid", "exact")


def _as_rows(value: Any, kind: str, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Validate one packed primitive table and return it as a (K, width) tensor."""
    width, layout = _LAYOUT[kind]
    name = f"World({kind})"
    if value is None:
        return torch.empty(0, width, dtype=dtype, device=device)
    if not isinstance(value, torch.Tensor):
        try:
            value = torch.as_tensor(np.asarray(value, dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise InputError(f"{name}: expected rows {layout}, got {value!r:.80}") from exc
    if value.dim() == 1 and value.numel() == width:
        value = value.unsqueeze(0)
    if value.dim() != 2 or value.shape[1] != width:
        raise ShapeError(f"{name}: expected shape (K, {width}) as {layout}, got {describe(value)}")
    if not value.is_floating_point():
        value = value.to(torch.float64)
    check_finite(value, name)
    value = value.to(device=device, dtype=dtype)
    # again after the cast: 1e39 is finite in float64 and infinite in float32
    check_coordinates(value, name)
    sizes = {"cuboids": value[:, 7:10], "cylinders": value[:, 7:9]}.get(kind, value[:, -1:])
    if bool((sizes < 0).any()):
        raise InputError(f"{name}: sizes and radii must be >= 0, got {sizes.min().item():.4g}")
    if kind in ("cuboids", "cylinders"):
        qn = value[:, 3:7].norm(dim=1)
        if bool((qn < 1e-9).any()):
            raise InputError(f"{name}: quaternions (qx, qy, qz, qw) must be non-zero")
        value = value.clone()
        value[:, 3:7] = value[:, 3:7] / qn.unsqueeze(1)
    return value


def _as_meshes(meshes: Any) -> list:
    """A list of trimesh.Trimesh in the world frame; ``(mesh, pose (4, 4))`` pairs are applied."""
    if not meshes:
        return []  # primitive worlds need no mesh library
    import trimesh

    out = []
    for i, item in enumerate(meshes or []):
        mesh, pose = (item, None) if isinstance(item, trimesh.Trimesh) else (None, None)
        if mesh is None and isinstance(item, (tuple, list)) and len(item) == 2:
            mesh, pose = item
        if not isinstance(mesh, trimesh.Trimesh):
            raise InputError(
                f"World(meshes[{i}]): expected a trimesh.Trimesh or (Trimesh, pose 4x4), "
                f"got {describe(item)}"
            )
        if len(mesh.faces) == 0:
            raise InputError(f"World(meshes[{i}]): the mesh has no faces")
        mesh = mesh.copy()
        if pose is not None:
            pose = np.asarray(pose.cpu() if isinstance(pose, torch.Tensor) else pose, float)
            if pose.shape != (4, 4) or not np.isfinite(pose).all():
                raise InputError(f"World(meshes[{i}]): pose must be a finite 4x4 matrix")
            mesh.apply_transform(pose)
        vertices = torch.as_tensor(np.asarray(mesh.vertices, dtype=np.float64))
        check_coordinates(vertices, f"World(meshes[{i}]) vertices")
        out.append(mesh)
    return out


class World:
    """Obstacles for collision checking: boxes, cylinders, capsules, spheres, meshes, points.

    Primitives are given as packed rows (tensors, arrays or nested lists), one row per obstacle:

    * ``cuboids``: (K, 10) as (x, y, z, qx, qy, qz, qw, size_x, size_y, size_z): oriented boxes,
      centre, orientation as a quaternion (MoveIt order, normalised here) and full side lengths;
    * ``cylinders``: (K, 9) as (x, y, z, qx, qy, qz, qw, height, radius): solid cylinders along
      their local z axis, centred (MoveIt's convention);
    * ``capsules``: (K, 7) as (x0, y0, z0, x1, y1, z1, radius);
    * ``spheres``: (K, 4) as (x, y, z, radius);
    * ``meshes``: trimesh.Trimesh objects in the world frame, or ``(mesh, pose (4, 4))`` pairs;
    * ``points``: (N, 3) point cloud, each point a ball of ``point_radius`` metres.

    Primitives are exact. Meshes need not be closed: inside means a generalised winding number
    above 1/2 (see :mod:`torchplan.world._mesh`). How meshes are checked, ``mesh_mode``:

    * ``"grid"``: baked with the point cloud into one signed-distance grid of
      ``grid_resolution`` metres, looked up trilinearly (see :mod:`torchplan.world._field`).
      The lookup is a lower bound of the true distance everywhere (the interpolation error is
      bounded and subtracted), so a grid never calls free what touches a mesh. Fast on any
      device; the grid holds at most ``grid_max_nodes`` nodes.
    * ``"exact"``: closest-point queries on the meshes' bounding-volume hierarchy for every
      query point, signed by the winding number (needs the ``mesh`` extra, NVIDIA Warp; on the
      CPU or CUDA). No grid, no resolution; slower per point.
    * ``"auto"`` (default): ``"grid"`` when the grid fits ``grid_max_nodes``, else ``"exact"``.

    ``mesh_backend`` picks the closest-point library: ``"warp"``, ``"trimesh"`` (slow; no extra
    needed, grid mode only in practice) or ``"auto"`` (Warp when installed). Point clouds are
    always baked into the grid. All lengths are metres.

    A world made by :meth:`stack` holds P worlds at once (``batch_size == P``); its
    :meth:`distance` takes points (P, ..., 3).
    """

    def __init__(
        self,
        cuboids: Any = None,
        cylinders: Any = None,
        capsules: Any = None,
        spheres: Any = None,
        meshes: Sequence | None = None,
        points: Any = None,
        *,
        point_radius: float = 0.0,
        grid_resolution: float = 0.01,
        grid_padding: float = 0.05,
        mesh_mode: str = "auto",
        mesh_backend: str = "auto",
        grid_max_nodes: int = MAX_FIELD_NODES,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> None:
        device = torch.device(device or "cpu")
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise DTypeError(f"World(dtype): expected a floating torch.dtype, got {dtype!r}")
        for name, v in (("grid_resolution", grid_resolution), ("grid_padding", grid_padding)):
            if not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise InputError(f"World({name}): expected a positive number of metres, got {v!r}")
        if not isinstance(point_radius, (int, float)) or not 0 <= point_radius < 1e9:
            raise InputError(f"World(point_radius): expected a number >= 0, got {point_radius!r}")
        rows = {
            kind: _as_rows(value, kind, dtype, device)
            for kind, value in (
                ("cuboids", cuboids),
                ("cylinders", cylinders),
                ("capsules", capsules),
                ("spheres", spheres),
            )
        }
        mesh_list = _as_meshes(meshes)
        cloud = None
        if points is not None:
            cloud = torch.as_tensor(points) if not isinstance(points, torch.Tensor) else points
            check_tensor(cloud, "World(points)", shape=("N", 3))
            cloud = check_coordinates(cloud.to(torch.float64), "World(points)")
            if cloud.shape[0] == 0:
                cloud = None
        if mesh_mode not in MESH_MODES:
            raise InputError(f"World(mesh_mode): expected one of {MESH_MODES}, got {mesh_mode!r}")
        if mesh_backend not in MESH_BACKENDS:
            raise InputError(
                f"World(mesh_backend): expected one of {MESH_BACKENDS}, got {mesh_backend!r}"
            )
        if isinstance(grid_max_nodes, bool) or not isinstance(grid_max_nodes, int):
            raise InputError(f"World(grid_max_nodes): expected an int, got {grid_max_nodes!r}")
        if grid_max_nodes < 8:
            raise InputError(f"World(grid_max_nodes): expected >= 8, got {grid_max_nodes}")
        mode = mesh_mode
        if mesh_list and mode == "auto":
            mode = _auto_mode(
                mesh_list,
                cloud,
                point_radius,
                grid_resolution,
                grid_padding,
                grid_max_nodes,
                mesh_backend,
            )
        exact = None
        if mesh_list and mode == "exact":
            if mesh_backend == "trimesh":
                raise InputError(
                    "World(mesh_mode='exact'): exact mesh distances need mesh_backend 'warp' "
                    "(or 'auto'); trimesh's queries are too slow for checking"
                )
            if not warp_available():
                raise ImportError(
                    "World(mesh_mode='exact') needs NVIDIA Warp: pip install 'torchplan[mesh]' "
                    "(warp-lang), or use mesh_mode='grid'"
                )
            exact = MeshQuery(mesh_list, "warp", device)
        field = None
        if (mesh_list and exact is None) or cloud is not None:
            query = MeshQuery(mesh_list, mesh_backend) if mesh_list and exact is None else None
            grid = build_field(
                mesh_list if query is not None else [],
                None if cloud is None else cloud.cpu().numpy(),
                float(point_radius),
                float(grid_resolution),
                float(grid_padding),
                mesh_query=query,
                max_nodes=grid_max_nodes,
            )
            field = {
                "values": torch.as_tensor(grid.values).unsqueeze(0),
                "origin": torch.as_tensor(grid.origin).unsqueeze(0),
                "spacing": torch.tensor([grid.spacing], dtype=torch.float64),
                "dims": torch.tensor([grid.values.shape], dtype=torch.int64),
                "padding": torch.tensor([grid.padding], dtype=torch.float64),
            }
        self._init(
            {k: v.unsqueeze(0) for k, v in rows.items()},
            {k: torch.tensor([v.shape[0]], device=device) for k, v in rows.items()},
            field,
            [mesh_list],
            [None if cloud is None else cloud],
            batched=False,
            dtype=dtype,
            device=device,
            exact=[exact],
        )

    def _init(
        self, rows, counts, field, meshes, clouds, *, batched, dtype, device, exact=None
    ) -> None:
        """Store packed rows (P, K, width) and derive the forms the distance kernels use."""
        self._rows = {k: v.to(device=device, dtype=dtype) for k, v in rows.items()}
        self._counts = {k: v.to(device) for k, v in counts.items()}
        num_worlds = next(iter(self._rows.values())).shape[0]
        exact = list(exact) if exact is not None else [None] * num_worlds
        self._exact = [None if q is None else q.to(device) for q in exact]
        self._meshes = meshes
        self._clouds = clouds
        self._batched = batched
        self._dtype = dtype
        self._device = device
        self._field = None
        if field is not None:
            self._field = {
                k: v.to(device=device, dtype=torch.int64 if k == "dims" else dtype)
                for k, v in field.items()
            }
        self._derive()

    def _derive(self) -> None:
        b = self._rows["cuboids"]
        c = self._rows["cylinders"]
        # Points map into a shape's frame as p_local = (p - t) @ R; for all shapes of a kind at
        # once this is one matrix product with R stacked side by side, (3, 3K).
        self._box = (*self._frames(b[..., :3], b[..., 3:7]), b[..., 7:10] / 2)
        self._cyl = (*self._frames(c[..., :3], c[..., 3:7]), c[..., 8], c[..., 7] / 2)

    @staticmethod
    def _frames(center: torch.Tensor, quat: torch.Tensor):
        num_worlds, k = center.shape[:2]
        rot = quat_xyzw_to_matrix(quat)  # (P, K, 3, 3), columns = local axes in the world
        proj = rot.permute(0, 2, 1, 3).reshape(num_worlds, 3, 3 * k)
        offset = (center.unsqueeze(-1) * rot).sum(-2).reshape(num_worlds, 1, 3 * k)
        return proj, offset

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_moveit_scene(cls, path: Any, **kwargs: Any) -> World:
        """Read a MoveIt PlanningScene YAML (MotionBenchMaker's ``sceneNNNN.yaml``).

        Boxes, cylinders, spheres and meshes of ``world.collision_objects`` with their poses;
        keyword arguments go to :class:`World` (``dtype``, ``device``, ...). Raises
        :class:`torchplan.world.SceneError` for a missing or malformed file.
        """
        from torchplan.world._moveit import read_planning_scene

        return cls(**read_planning_scene(path), **kwargs)

    @classmethod
    def stack(cls, worlds: Sequence[World]) -> World:
        """P worlds as one batched world (``batch_size == P``), for checking P problems at once.

        Each primitive kind is padded to the largest count among the worlds with inert,
        zero-size entries far away; distance grids are padded to a common shape. All worlds must
        share a dtype and a device. Stacked worlds may be stacked again (their worlds are
        concatenated).
        """
        worlds = list(worlds)
        if not worlds or not all(isinstance(w, World) for w in worlds):
            raise InputError(
                "World.stack(worlds): expected a non-empty sequence of World, got "
                + (describe(worlds[0]) if worlds else "an empty sequence")
            )
        dtype, device = worlds[0].dtype, worlds[0].device
        for i, w in enumerate(worlds):
            if w.device != device:
                raise DeviceError(f"World.stack(worlds[{i}]): on {w.device}, worlds[0] on {device}")
            if w.dtype != dtype:
                raise DTypeError(f"World.stack(worlds[{i}]): is {w.dtype}, worlds[0] is {dtype}")
        rows, counts = {}, {}
        for kind in _LAYOUT:
            k_max = max(w._rows[kind].shape[1] for w in worlds)
            inert = torch.tensor(_INERT[kind], dtype=dtype, device=device)
            padded = []
            for w in worlds:
                r = w._rows[kind]
                fill = inert.expand(r.shape[0], k_max - r.shape[1], -1)
                padded.append(torch.cat([r, fill], 1))
            rows[kind] = torch.cat(padded, 0)
            counts[kind] = torch.cat([w._counts[kind] for w in worlds])
        field = None
        if any(w._field is not None for w in worlds):
            field = cls._stack_fields(worlds, dtype, device)
        out = cls.__new__(cls)
        out._init(
            rows,
            counts,
            field,
            [m for w in worlds for m in w._meshes],
            [c for w in worlds for c in w._clouds],
            batched=True,
            dtype=dtype,
            device=device,
            exact=[q for w in worlds for q in w._exact],
        )
        return out

    @staticmethod
    def _stack_fields(worlds, dtype, device) -> dict:
        parts = []
        for w in worlds:
            if w._field is not None:
                parts.append(w._field)
                continue
            n = w._rows["cuboids"].shape[0]
            parts.append(  # a tiny grid far away whose lookups are all >= FAR
                {
                    "values": torch.full((n, 2, 2, 2), FAR, dtype=dtype, device=device),
                    "origin": torch.full((n, 3), FAR, dtype=dtype, device=device),
                    "spacing": torch.ones(n, dtype=dtype, device=device),
                    "dims": torch.full((n, 3), 2, dtype=torch.int64, device=device),
                    "padding": torch.full((n,), FAR, dtype=dtype, device=device),
                }
            )
        shape = [max(p["values"].shape[i] for p in parts) for i in (1, 2, 3)]
        values = []
        for p in parts:
            v = p["values"]
            pad = (0, shape[2] - v.shape[3], 0, shape[1] - v.shape[2], 0, shape[0] - v.shape[1])
            values.append(torch.nn.functional.pad(v, pad, value=FAR))
        out = {
            k: torch.cat([p[k] for p in parts]) for k in ("origin", "spacing", "dims", "padding")
        }
        out["values"] = torch.cat(values)
        return out

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None):
        """A copy on ``device`` and/or in ``dtype`` (floating)."""
        device = torch.device(device) if device is not None else self._device
        dtype = dtype or self._dtype
        if not dtype.is_floating_point:
            raise DTypeError(f"World.to(dtype): expected a floating dtype, got {dtype}")
        if device == self._device and dtype == self._dtype:
            return self
        out = World.__new__(World)
        out._init(
            self._rows,
            self._counts,
            self._field,
            self._meshes,
            self._clouds,
            batched=self._batched,
            dtype=dtype,
            device=device,
            exact=self._exact,
        )
        return out

    # ------------------------------------------------------------------ properties
    @property
    def device(self) -> torch.device:
        return self._device

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    @property
    def batch_size(self) -> int | None:
        """P for a stacked world, None for a single one."""
        return self._rows["cuboids"].shape[0] if self._batched else None

    def _packed(self, kind: str) -> torch.Tensor:
        rows = self._rows[kind]
        if self._batched:
            return rows
        return rows[0]

    @property
    def cuboids(self) -> torch.Tensor:
        """(K, 10) or (P, K, 10) rows (x, y, z, qx, qy, qz, qw, size_x, size_y, size_z)."""
        return self._packed("cuboids")

    @property
    def cylinders(self) -> torch.Tensor:
        """(K, 9) or (P, K, 9) rows (x, y, z, qx, qy, qz, qw, height, radius)."""
        return self._packed("cylinders")

    @property
    def capsules(self) -> torch.Tensor:
        """(K, 7) or (P, K, 7) rows (x0, y0, z0, x1, y1, z1, radius)."""
        return self._packed("capsules")

    @property
    def spheres(self) -> torch.Tensor:
        """(K, 4) or (P, K, 4) rows (x, y, z, radius)."""
        return self._packed("spheres")

    @property
    def counts(self) -> dict[str, torch.Tensor]:
        """Real (unpadded) obstacles per kind: (P,) int64 each (P = 1 for a single world)."""
        return dict(self._counts)

    @property
    def meshes(self) -> list:
        """The meshes (trimesh, world frame) of each world: a list per world."""
        return [list(m) for m in self._meshes]

    @property
    def has_field(self) -> bool:
        """Whether meshes or points were baked into a distance grid."""
        return self._field is not None

    @property
    def has_exact_meshes(self) -> bool:
        """Whether some meshes are checked exactly (``mesh_mode="exact"``), without a grid."""
        return any(q is not None for q in self._exact)

    @property
    def mesh_mode(self) -> str | None:
        """How this world's meshes are checked: ``"grid"``, ``"exact"``, ``"mixed"`` (stacked
        worlds of both kinds) or None without meshes."""
        has_mesh = [bool(m) for m in self._meshes]
        modes = {"exact" if q is not None else "grid" for q, m in zip(self._exact, has_mesh) if m}
        if not modes:
            return None
        return modes.pop() if len(modes) == 1 else "mixed"

    @property
    def is_empty(self) -> bool:
        return (
            self._field is None
            and not self.has_exact_meshes
            and all(v.shape[1] == 0 for v in self._rows.values())
        )

    def bounds(self) -> torch.Tensor:
        """(P, 2, 3) lower and upper corners of each world's obstacles (and distance grid box).

        A world with no obstacles gets lower = +inf and upper = -inf.
        """
        lows, highs = [], []
        for kind, rows in self._rows.items():
            if rows.shape[1] == 0:
                continue
            if kind == "cuboids":
                # the box's axis-aligned extent: |R| @ half_extents
                rot = quat_xyzw_to_matrix(rows[..., 3:7])
                ext = (rot.abs() * (rows[..., 7:10] / 2).unsqueeze(-2)).sum(-1)
                lo, hi = rows[..., :3] - ext, rows[..., :3] + ext
            elif kind == "cylinders":
                # per axis i: half_height |a_i| + radius sqrt(1 - a_i^2), a = the cylinder axis
                axis = quat_xyzw_to_matrix(rows[..., 3:7])[..., :, 2]
                half, radius = rows[..., 7:8] / 2, rows[..., 8:9]
                ext = half * axis.abs() + radius * (1 - axis * axis).clamp_min(0).sqrt()
                lo, hi = rows[..., :3] - ext, rows[..., :3] + ext
            elif kind == "capsules":
                r = rows[..., 6:7]
                lo = torch.minimum(rows[..., :3], rows[..., 3:6]) - r
                hi = torch.maximum(rows[..., :3], rows[..., 3:6]) + r
            else:
                lo, hi = rows[..., :3] - rows[..., 3:4], rows[..., :3] + rows[..., 3:4]
            real = torch.arange(rows.shape[1], device=self._device) < self._counts[kind][:, None]
            inf = torch.tensor(float("inf"), dtype=self._dtype, device=self._device)
            lows.append(torch.where(real[..., None], lo, inf).amin(1))
            highs.append(torch.where(real[..., None], hi, -inf).amax(1))
        if self._field is not None:
            f = self._field
            # the whole grid box: the grid's values are only bounded outside it
            top = f["origin"] + (f["dims"].to(self._dtype) - 1) * f["spacing"].unsqueeze(-1)
            real = f["origin"][:, 0] < FAR / 2
            inf = torch.tensor(float("inf"), dtype=self._dtype, device=self._device)
            lows.append(torch.where(real[:, None], f["origin"], inf))
            highs.append(torch.where(real[:, None], top, -inf))
        num_worlds = self._rows["cuboids"].shape[0]
        if self.has_exact_meshes:
            far = float("inf")
            lo = torch.full((num_worlds, 3), far, dtype=self._dtype, device=self._device)
            hi = torch.full((num_worlds, 3), -far, dtype=self._dtype, device=self._device)
            for p, query in enumerate(self._exact):
                if query is not None:
                    lo[p] = torch.as_tensor(query.vertices.min(0), dtype=self._dtype)
                    hi[p] = torch.as_tensor(query.vertices.max(0), dtype=self._dtype)
            lows.append(lo)
            highs.append(hi)
        if not lows:
            lo = torch.full((num_worlds, 3), float("inf"), dtype=self._dtype, device=self._device)
            return torch.stack([lo, -lo], 1)
        return torch.stack([torch.stack(lows).amin(0), torch.stack(highs).amax(0)], 1)

    def __repr__(self) -> str:
        n = {k: int(v.max()) if v.numel() else 0 for k, v in self._counts.items()}
        parts = [f"{k}={v}" for k, v in n.items() if v]
        if self._field is not None or self.has_exact_meshes:
            meshes = sum(len(m) for m in self._meshes)
            clouds = sum(c is not None for c in self._clouds)
            parts.append(f"meshes={meshes} ({self.mesh_mode}), point_clouds={clouds}")
        batch = f"batch_size={self.batch_size}, " if self._batched else ""
        dtype = str(self._dtype).removeprefix("torch.")
        return f"World({batch}{', '.join(parts) or 'empty'}, {dtype}, {self._device})"

    # ------------------------------------------------------------------ distances
    def distance(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance from each point to the nearest obstacle (negative inside one).

        points: (..., 3) for a single world, (P, ..., 3) for a stacked one; on the world's device
        and in its dtype. Returns (...,) or (P, ...); +inf for an empty world. Differentiable in
        ``points``.
        """
        check_tensor(points, "World.distance(points)", floating=True)
        if points.dim() == 0 or points.shape[-1] != 3:
            raise ShapeError(
                f"World.distance(points): expected shape (..., 3), got {describe(points)}"
            )
        num_worlds = self._rows["cuboids"].shape[0]
        if self._batched and (points.dim() < 2 or points.shape[0] != num_worlds):
            raise ShapeError(
                f"World.distance(points): this stacked world holds {num_worlds} worlds; expected "
                f"shape ({num_worlds}, ..., 3), got {describe(points)}"
            )
        if points.device != self._device:
            raise DeviceError(
                f"World.distance(points): the world is on {self._device}, got {describe(points)}"
            )
        if points.dtype != self._dtype:
            raise DTypeError(
                f"World.distance(points): the world is {self._dtype}, got {describe(points)}; "
                "use world.to(dtype=...)"
            )
        check_finite(points, "World.distance(points)")
        lead = points.shape[:-1]
        flat = points.reshape(num_worlds, -1, 3) if self._batched else points.reshape(1, -1, 3)
        out = self._distance(flat)
        return out.reshape(lead)

    def distance_lipschitz(self) -> float:
        """A Lipschitz constant (>= 1) of :meth:`distance` in the query point.

        Primitives give exact signed distances (1-Lipschitz). A baked distance grid is looked
        up trilinearly: inside it each partial derivative is a blend of the node differences
        along that axis, so the gradient is at most ``g = (Σ_a (max |Δ_a v| / h)²)^½``;
        outside, the fallback ``d(c) - e`` moves at most ``g`` along the grid face and 1 across
        it, so ``(g² + 1)^½`` bounds both (and the minimum with the primitives). Motion
        certification scales its clearance rates by it.

        Exact mesh distances (``mesh_mode="exact"``) are distances to the surface, 1-Lipschitz;
        their sign comes from the winding number, which for a closed mesh flips only at the
        surface. Across a hole of an unclosed mesh it can flip away from the surface: the
        bound then holds for the distance to the surface (contact), not for the inside test.
        """
        field = self._field
        if field is None:
            return 1.0
        values = field["values"].detach().to("cpu", torch.float64)
        dims = field["dims"].detach().cpu().tolist()
        spacing = field["spacing"].detach().to("cpu", torch.float64).tolist()
        worst = 0.0
        for p, (dx, dy, dz) in enumerate(dims):  # setup only: one pass per stacked world
            v = values[p, :dx, :dy, :dz]
            g = [
                float(v.diff(dim=a).abs().max()) / spacing[p] if v.shape[a] > 1 else 0.0
                for a in range(3)
            ]
            worst = max(worst, math.sqrt(sum(x * x for x in g)))
        return max(1.0, math.sqrt(worst * worst + 1.0))

    def packed_distance(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distances of points packed per world: (P, M, 3) -> (P, M), row p against
        world p (P = 1 for a single world).

        The hot-path entry for callers that validated their points already: no shape, device,
        dtype or finiteness checks (:meth:`distance` does them). Chunked over M to bound
        temporaries.
        """
        return self._distance(points)

    def indexed_distance(self, points: torch.Tensor, world_index: torch.Tensor) -> torch.Tensor:
        """Signed distances of points each in its own world: (M, 3), (M,) int64 -> (M,).

        Packs each world's points into the rows of one (P, M_max, 3) block (one host sync sizes
        it), so any mix of worlds costs one batched query. Unchecked, as :meth:`packed_distance`.
        """
        m = points.shape[0]
        if m == 0:
            return points.new_zeros(0)
        if not self._batched:
            return self._distance(points.unsqueeze(0))[0]
        num_worlds = self._rows["cuboids"].shape[0]
        order = torch.argsort(world_index, stable=True)
        sorted_w = world_index[order]
        counts = torch.bincount(sorted_w, minlength=num_worlds)
        width = int(counts.max())
        start = torch.cumsum(counts, 0) - counts
        rank = torch.arange(m, device=points.device) - start[sorted_w]
        block = points[:1].expand(num_worlds * width, 3).clone()
        slot = sorted_w * width + rank
        block[slot] = points[order]
        dist = self._distance(block.view(num_worlds, width, 3)).reshape(-1)
        out = torch.empty_like(dist[:m])
        out[order] = dist[slot]
        return out

    def _distance(self, points: torch.Tensor) -> torch.Tensor:
        """Unchecked: points (P, M, 3) -> (P, M), chunked over M to bound temporaries."""
        m = points.shape[1]
        width = 1 + sum(v.shape[1] for v in self._rows.values())
        step = max(1, _CHUNK_ELEMENTS // width)
        if m <= step:
            return self._distance_block(points)
        return torch.cat(
            [self._distance_block(points[:, i : i + step]) for i in range(0, m, step)], 1
        )

    def _distance_block(self, points: torch.Tensor) -> torch.Tensor:
        num_worlds, m = points.shape[:2]
        best = torch.full((num_worlds, m), float("inf"), dtype=points.dtype, device=points.device)
        if self._rows["cuboids"].shape[1]:
            proj, offset, half = self._box
            local = (exact_matmul(points, proj) - offset).view(num_worlds, m, half.shape[1], 3)
            best = torch.minimum(best, box_distance(local, half.unsqueeze(1)).amin(-1))
        if self._rows["cylinders"].shape[1]:
            proj, offset, radius, half_height = self._cyl
            local = (exact_matmul(points, proj) - offset).view(num_worlds, m, radius.shape[1], 3)
            d = cylinder_distance(local, radius.unsqueeze(1), half_height.unsqueeze(1))
            best = torch.minimum(best, d.amin(-1))
        caps = self._rows["capsules"]
        if caps.shape[1]:
            c = caps.unsqueeze(1)
            d = capsule_distance(points.unsqueeze(2), c[..., :3], c[..., 3:6], c[..., 6])
            best = torch.minimum(best, d.amin(-1))
        balls = self._rows["spheres"]
        if balls.shape[1]:
            d = sphere_distance(points.unsqueeze(2), balls[:, None, :, :3], balls[:, None, :, 3])
            best = torch.minimum(best, d.amin(-1))
        if self._field is not None:
            f = self._field
            d = field_distance(
                points, f["values"], f["origin"], f["spacing"], f["dims"], f["padding"]
            )
            best = torch.minimum(best, d)
        if any(q is not None for q in self._exact):  # one BVH per world
            rows = [
                row if q is None else torch.minimum(row, q.signed_distance(pts))
                for row, pts, q in zip(best.unbind(0), points.unbind(0), self._exact)
            ]
            best = torch.stack(rows)
        return best


def _auto_mode(meshes, cloud, point_radius, spacing, padding, max_nodes, backend) -> str:
    """``"grid"`` when the meshes' (and points') grid fits ``max_nodes``, else ``"exact"``."""
    parts = [np.asarray(m.vertices, dtype=np.float64) for m in meshes]
    if cloud is not None:
        parts.append(cloud.cpu().numpy())
    allv = np.concatenate(parts)
    pad = max(float(padding), 2 * float(spacing)) + float(point_radius)
    dims = grid_shape(allv.min(0) - pad, allv.max(0) + pad, float(spacing))
    if math.prod(dims) <= max_nodes:
        return "grid"
    if backend == "trimesh" or not warp_available():
        raise InputError(
            f"World(meshes): a distance grid of {dims} nodes at grid_resolution {spacing} m "
            f"exceeds grid_max_nodes {max_nodes:,}, and exact mesh distances need NVIDIA Warp "
            "(pip install 'torchplan[mesh]'); pass a larger grid_resolution or grid_max_nodes"
        )
    return "exact"
