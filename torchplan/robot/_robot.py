"""The robot model: pytorch-kinematics kinematics, a sphere approximation, self-collision pairs.

``Robot`` holds, on one device and in one dtype:

* the kinematic tree as parsed by pytorch-kinematics (``robot.chain``), which is the oracle for
  ``forward_kinematics``;
* a sphere model: S spheres, each fixed in one link's frame, posed for a batch of
  configurations by a lean batched path (``robot.spheres(q)``, see ``_kinematics.py``);
* the sphere pairs to test for self-collision (see ``_self_collision.py``).

Configurations are ``q: (B, dof)`` in ``robot.joint_names`` order, radians and metres.
"""

from __future__ import annotations

import copy
import logging
import math
import os
from collections.abc import Mapping
from functools import cached_property
from typing import Any

import numpy as np
import torch

from torchplan._rotations import wrap_angle
from torchplan.errors import (
    DeviceError,
    DTypeError,
    InputError,
    ShapeError,
    SphereSpecError,
    check_finite,
    check_positive_int,
    check_tensor,
    describe,
)
from torchplan.robot._kinematics import KinematicModel, LinkDrive
from torchplan.robot._lever_arms import SphereLeverArms, sphere_lever_arms
from torchplan.robot._self_collision import SelfCollisionPairs, compute_self_collision_pairs
from torchplan.robot._spheres import check_sphere_rows, read_sphere_file
from torchplan.robot._urdf import (
    Geometry,
    JointInfo,
    RobotDescription,
    geometry_mesh,
    load_collision_mesh,
    parse_srdf_disabled,
    parse_urdf,
)

__all__ = ["Robot", "limit_tolerance"]

_LOG = logging.getLogger("torchplan")

SphereSource = str | os.PathLike | Mapping[str, Any] | None


class Robot:
    """A robot for batched collision checking: kinematics, spheres, self-collision pairs.

    Build one with :meth:`from_urdf`, :meth:`builtin` or :meth:`free_flyer`.

    Attributes:
        name: the robot's name.
        dof: number of independent joints (fixed, mimic and frozen joints excluded).
        joint_names: (dof,) names, the column order of ``q``.
        lower, upper: (dof,) limits (rad or m); ``-pi, pi`` for continuous joints, which take
            any angle (see :meth:`normalize` for values read from files).
        continuous: (dof,) bool, True for wrap-around joints (no limits).
        frozen_joints: {name: value} of the movable joints that are not DOFs (see
            :meth:`with_frozen`).
        link_names: (L,) every link, in the order of ``forward_kinematics``.
        sphere_links: (S,) int64, the link (index into ``link_names``) carrying each sphere.
        sphere_radii: (S,) radii.
        self_collision_pairs: (P, 2) int64 sphere-index pairs tested for self-collision.
        is_free_flyer: True for :meth:`free_flyer` bodies.
        chain: the pytorch-kinematics chain (on this robot's device and dtype).
    """

    def __init__(
        self,
        description: RobotDescription,
        sphere_model: Mapping[str, np.ndarray],
        *,
        end_link: str | None = None,
        frozen: Mapping[str, float] | None = None,
        srdf_disabled: list[tuple[str, str]] | None = None,
        self_collision_samples: int = 10_000,
        seed: int = 0,
        is_free_flyer: bool = False,
        collision_meshes: dict | None = None,
    ):
        desc = description
        self._build_args = {
            "description": desc,
            "sphere_model": sphere_model,
            "end_link": end_link,
            "srdf_disabled": srdf_disabled,
            "self_collision_samples": self_collision_samples,
            "seed": seed,
            "is_free_flyer": is_free_flyer,
            "collision_meshes": collision_meshes,
        }
        self.name = desc.name
        self.is_free_flyer = is_free_flyer
        self._desc = desc
        self._given_meshes = collision_meshes
        self.link_names = list(desc.link_names)

        dof_links = _dof_links(desc, end_link)
        self.joint_names = [desc.joints[i].name for i in dof_links]
        self.dof = len(self.joint_names)
        self._frozen = _frozen_values(desc, dof_links, frozen)
        drives = _link_drives(desc, dof_links, self._frozen)
        self._drives = drives
        M, c = _pk_joint_map(desc, drives, self.dof)
        self._f64: dict[str, np.ndarray] = {
            "pk_M": M,
            "pk_c": c,
            "lower": np.array([desc.joints[i].lower for i in dof_links], dtype=np.float64),
            "upper": np.array([desc.joints[i].upper for i in dof_links], dtype=np.float64),
        }
        self._continuous = [desc.joints[i].continuous for i in dof_links]

        sphere_links, rows_all = _sphere_table(desc, sphere_model, drives)
        self._f64["spheres_local"] = rows_all
        self._sphere_links_np = sphere_links
        self._kin = _kinematic_model(desc, drives, sphere_links, rows_all)
        self.device = torch.device("cpu")
        self.dtype = torch.float32
        self.chain = desc.chain
        self._materialise()

        work = self._kin.to("cpu", torch.float32)
        self._self_collision = compute_self_collision_pairs(
            link_names=self.link_names,
            parents=desc.parents,
            link_body=self._kin.link_body,
            sphere_links=sphere_links,
            srdf_disabled=srdf_disabled,
            pose_spheres=work.pose_spheres,
            sample=lambda n, gen: self._sample_f64(n, gen).to(torch.float32),
            num_samples=self_collision_samples,
            seed=seed,
        )
        self.self_collision_pairs = torch.as_tensor(self._self_collision.pairs)

    # ------------------------------------------------------------------ construction helpers
    def _materialise(self) -> None:
        kw = {"device": self.device, "dtype": self.dtype}
        f = self._f64
        self.lower = torch.as_tensor(f["lower"], **kw)
        self.upper = torch.as_tensor(f["upper"], **kw)
        self.continuous = torch.as_tensor(self._continuous, dtype=torch.bool, device=self.device)
        self._pk_M = torch.as_tensor(f["pk_M"], **kw)
        self._pk_c = torch.as_tensor(f["pk_c"], **kw)
        self.sphere_links = torch.as_tensor(self._sphere_links_np, device=self.device)
        self.sphere_radii = torch.as_tensor(f["spheres_local"][:, 3], **kw)
        self.spheres_local = torch.as_tensor(f["spheres_local"], **kw)

    @classmethod
    def from_urdf(
        cls,
        path: str | os.PathLike,
        spheres: SphereSource = "auto",
        srdf: str | os.PathLike | None = None,
        end_link: str | None = None,
        *,
        package_dirs: Mapping[str, str | os.PathLike] | None = None,
        mesh_roots: list[str | os.PathLike] | None = None,
        frozen: Mapping[str, float] | None = None,
        fit_config: Any = None,
        self_collision_samples: int = 10_000,
        seed: int = 0,
    ) -> Robot:
        """Load a robot from a URDF file (or URDF XML string).

        Args:
            path: the URDF. Mesh paths may be ``package://``, ``file://``, absolute or relative
                to the URDF (see ``package_dirs``).
            spheres: the sphere model.
                ``"auto"`` (default): the URDF's own ``<collision>`` spheres as given, every
                other collision geometry (meshes, boxes, cylinders) fitted by the conservative
                fitter (``torchplan.robot.fit_spheres``; cached on disk).
                A path: a spherized URDF (``.urdf``) or a cuRobo-layout YAML (``.yml``).
                A mapping ``{link: (K, 4) array of (x, y, z, r)}`` in link frames.
                ``None``: no spheres (kinematics only).
            srdf: a MoveIt SRDF whose ``<disable_collisions>`` pairs are not self-checked;
                without one, adjacent links and pairs that never touch over
                ``self_collision_samples`` random configurations are skipped. With or without
                one, pairs that touch in nearly every sample are skipped with a warning (see
                ``robot.self_collision``). Entries naming links the URDF lacks are ignored
                with a warning.
            end_link: plan for the joints from the root to this link only; other movable joints
                are frozen (see ``frozen``). All links keep their spheres.
            package_dirs: ``{package name: folder}`` for ``package://`` mesh paths.
            mesh_roots: folders the collision meshes must lie in. When given, a mesh path that
                resolves (symbolic links followed) outside all of them is refused without
                being looked at, so a URDF cannot probe the file system beyond them.
            frozen: ``{joint name: value}`` for joints outside ``end_link``'s chain (default
                0, clamped into the limits); see :meth:`with_frozen`.
            fit_config: a ``SphereFitConfig`` for ``"auto"``.
            self_collision_samples, seed: the sampling of the self-collision rule.

        Raises:
            URDFError: missing or unparsable URDF/SRDF, unsupported joints.
            MeshError: a collision mesh needed for fitting is missing or unreadable.
            UnknownLinkError: ``spheres``, ``srdf`` or ``end_link`` names an unknown link.
            SphereSpecError: a malformed sphere file.
        """
        desc = parse_urdf(path, package_dirs=package_dirs, mesh_roots=mesh_roots)
        model = cls._resolve_spheres(desc, spheres, fit_config)
        disabled = parse_srdf_disabled(srdf, desc.link_names) if srdf is not None else None
        if isinstance(self_collision_samples, bool) or not isinstance(self_collision_samples, int):
            raise InputError(
                "Robot.from_urdf(self_collision_samples): expected an int >= 0, got "
                f"{self_collision_samples!r}"
            )
        if self_collision_samples < 0:
            raise InputError(
                "Robot.from_urdf(self_collision_samples): expected an int >= 0, got "
                f"{self_collision_samples}"
            )
        return cls(
            desc,
            model,
            end_link=end_link,
            frozen=frozen,
            srdf_disabled=disabled,
            self_collision_samples=self_collision_samples,
            seed=seed,
        )

    @staticmethod
    def _resolve_spheres(
        desc: RobotDescription, spheres: SphereSource, fit_config: Any
    ) -> dict[str, np.ndarray]:
        if spheres is None:
            return {}
        if isinstance(spheres, Mapping):
            model = {}
            for link, rows in spheres.items():
                rows = np.asarray(
                    rows.detach().cpu() if isinstance(rows, torch.Tensor) else rows,
                    dtype=np.float64,
                )
                if rows.ndim != 2 or rows.shape[1] != 4:
                    raise SphereSpecError(
                        f"Robot.from_urdf(spheres): link {link!r} needs (K, 4) rows of "
                        f"(x, y, z, r), got shape {rows.shape}"
                    )
                model[str(link)] = rows
        elif isinstance(spheres, str) and spheres == "auto":
            model = _auto_spheres(desc, fit_config)
        elif isinstance(spheres, (str, os.PathLike)):
            model = read_sphere_file(spheres)
        else:
            raise SphereSpecError(
                "Robot.from_urdf(spheres): expected 'auto', a sphere file path, a mapping "
                f"link -> (K, 4) array, or None; got {describe(spheres)}"
            )
        source = f"Robot.from_urdf(spheres={str(spheres)[:80]!r})"
        for link, rows in model.items():
            desc.link_index(link, source)
            check_sphere_rows(rows, link, source)  # every source, fitted and cached ones too
        return model

    @classmethod
    def builtin(cls, name: str) -> Robot:
        """A robot that ships with torchplan (no files needed). Known: ``"panda"``.

        ``"panda"``: the Franka Emika Panda, 7 DOF, kinematics and joint limits from Franka's
        published data, fingers fixed 0.065 m apart each side, 116 spheres fitted
        conservatively (1 mm) to the MotionBenchMaker collision meshes by
        :func:`torchplan.robot.fit_spheres`, tighter on the wrist and gripper.
        """
        from torchplan.robot._builtin import BUILTINS, load_builtin

        if name not in BUILTINS:
            raise InputError(
                f"Robot.builtin(name): unknown robot {name!r}; known: {', '.join(sorted(BUILTINS))}"
            )
        return load_builtin(cls, name)

    @classmethod
    def free_flyer(
        cls,
        mesh_or_spheres: Any,
        bounds: Any,
        *,
        fit_config: Any = None,
        name: str = "free_flyer",
    ) -> Robot:
        """A free-flying rigid body: 6 DOF, ``q = (x, y, z, yaw, pitch, roll)``.

        The pytorch-kinematics chain is: prismatic x, y, z, then revolute z (yaw), y (pitch),
        x (roll), so the body's pose is ``T = Trans(x, y, z) @ Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
        Limits: ``bounds`` on x, y, z; yaw and roll continuous in [-pi, pi); pitch in
        [-pi/2, pi/2].

        Args:
            mesh_or_spheres: a ``trimesh.Trimesh`` or mesh file path (spheres are fitted to it
                by :func:`torchplan.robot.fit_spheres`), or spheres (S, 4) as (x, y, z, r) in
                the body frame (a tensor or array).
            bounds: (2, 3) ``[[x_min, y_min, z_min], [x_max, y_max, z_max]]`` in metres.
            fit_config: a ``SphereFitConfig`` for fitting a mesh.
        """
        from torchplan.robot._free_flyer import free_flyer

        return free_flyer(cls, mesh_or_spheres, bounds, fit_config=fit_config, name=name)

    # ------------------------------------------------------------------------- properties
    @property
    def num_spheres(self) -> int:
        """S, the number of spheres."""
        return int(self._kin.num_spheres)

    @property
    def frozen_joints(self) -> dict[str, float]:
        """joint name -> the value (rad or m) at which each movable joint that is not a DOF is
        held (the joints outside ``end_link``'s chain; mimic joints follow their leaders)."""
        return dict(self._frozen)

    def with_frozen(self, values: Mapping[str, float], *, clamp: bool = False) -> Robot:
        """This robot with its frozen joints held at ``values`` (``{joint name: value}``; joints
        not named keep their current value), e.g. a request's start state, as MoveIt holds the
        joints outside the planning group. Continuous values are wrapped, values within float32
        rounding of a limit clamped. Returns a new robot on the same device and dtype (its
        self-collision pairs recomputed for the new pose), or this one if nothing changes.

        Raises InputError for a name that is not a frozen joint, or a value outside its limits
        unless ``clamp`` (then it is clamped into them, with a ``torchplan`` log warning, as
        MoveIt fixes a start state out of bounds).
        """
        if not isinstance(values, Mapping):
            raise InputError(
                f"Robot.with_frozen(values): expected a mapping joint name -> value, got "
                f"{describe(values)}"
            )
        merged = {**self._frozen, **values}
        dofs = _dof_links(self._desc, self._end_link)
        snapped = _frozen_values(self._desc, dofs, merged, clamp=clamp)
        if snapped == self._frozen:
            return self
        new = type(self)(**{**self._build_args, "frozen": snapped})
        return new.to(device=self.device, dtype=self.dtype)

    @property
    def _end_link(self) -> str | None:
        return self._build_args["end_link"]

    @property
    def self_collision(self) -> SelfCollisionPairs:
        """The tested link pairs and why each other pair is skipped."""
        return self._self_collision

    @cached_property
    def collision_meshes(self) -> dict:
        """link name -> its collision geometry as one ``trimesh.Trimesh`` in the link frame.

        Primitives are meshed (cylinders and spheres circumscribed, so the mesh contains the
        shape). Loaded on first access; a missing mesh raises :class:`MeshError` here. Empty for
        built-in robots, which ship spheres but no meshes.
        """
        if self._given_meshes is not None:
            return dict(self._given_meshes)
        return {
            link: load_collision_mesh(geoms, link, "Robot.collision_meshes")
            for link, geoms in self._desc.collisions.items()
        }

    def sphere_model(self) -> dict[str, np.ndarray]:
        """link name -> (K, 4) float64 spheres (x, y, z, r) in the link frame."""
        out: dict[str, np.ndarray] = {}
        rows = self._f64["spheres_local"]
        for k in np.unique(self._sphere_links_np):
            out[self.link_names[k]] = rows[self._sphere_links_np == k].copy()
        return {name: out[name] for name in self.link_names if name in out}

    def sphere_lever_arms(self) -> SphereLeverArms:
        """Bounds (m) on each sphere's distance from the axis of every joint that moves it, over
        all configurations within the limits (float64): how fast a joint can move the sphere,
        which motion certificates need (see :class:`SphereLeverArms`)."""
        f = self._f64
        return sphere_lever_arms(
            self._desc,
            self._drives,
            f["lower"],
            f["upper"],
            f["spheres_local"],
            self._sphere_links_np,
        )

    def __repr__(self) -> str:
        return (
            f"Robot({self.name!r}, dof={self.dof}, links={len(self.link_names)}, "
            f"spheres={self.num_spheres}, self_pairs={len(self.self_collision_pairs)}, "
            f"{str(self.dtype).removeprefix('torch.')}, {self.device})"
        )

    # ------------------------------------------------------------------------ batched ops
    def check_q(self, q: object, name: str = "Robot(q)") -> torch.Tensor:
        """Validate configurations: a (B, dof) tensor of this robot's dtype and device, finite.

        Raises ShapeError, DTypeError, DeviceError or NonFiniteError (one host sync for NaN).
        """
        check_tensor(q, name, shape=("B", self.dof))
        assert isinstance(q, torch.Tensor)
        if q.dtype != self.dtype:
            raise DTypeError(
                f"{name}: expected a {str(self.dtype).removeprefix('torch.')} tensor of shape "
                f"(B, {self.dof}) like the robot, got {describe(q)} (use robot.to(dtype=...))"
            )
        if q.device != self.device:
            raise DeviceError(
                f"{name}: expected a tensor on {self.device} like the robot, got {describe(q)} "
                "(use robot.to(device))"
            )
        return check_finite(q, name)

    def spheres(
        self, q: torch.Tensor, *, check: bool = True, out: torch.Tensor | None = None
    ) -> torch.Tensor:
        """World spheres for configurations ``q: (B, dof)`` -> ``(B, S, 4)`` as (x, y, z, r).

        Differentiable in q. ``check=False`` skips input validation (and its NaN host sync) for
        callers that validated q already. ``out``: a contiguous (B, S, 4) tensor of q's dtype
        and device to write into, to reuse memory across calls (not for autograd).
        """
        if check:
            q = self.check_q(q, "Robot.spheres(q)")
            if out is not None:
                check_tensor(
                    out,
                    "Robot.spheres(out)",
                    shape=(q.shape[0], self.num_spheres, 4),
                    dtype=q.dtype,
                    device=q.device,
                )
                if not out.is_contiguous():
                    raise InputError("Robot.spheres(out): expected a contiguous tensor")
        return self._kin.pose_spheres(q, out=out)

    def forward_kinematics(self, q: torch.Tensor) -> torch.Tensor:
        """World transforms of every link, ``q: (B, dof)`` -> ``(B, L, 4, 4)``, through
        pytorch-kinematics (links in ``link_names`` order)."""
        q = self.check_q(q, "Robot.forward_kinematics(q)")
        th = q @ self._pk_M.T + self._pk_c
        frames = self.chain.forward_kinematics_tensor(th)  # (L, B, 4, 4): the one conversion
        return frames.transpose(0, 1)

    def link_transforms(self, q: torch.Tensor) -> torch.Tensor:
        """The same as :meth:`forward_kinematics` by torchplan's own lean path (faster)."""
        q = self.check_q(q, "Robot.link_transforms(q)")
        return self._kin.link_transforms(q)

    def within_limits(self, q: torch.Tensor) -> torch.Tensor:
        """``(B,)`` bool: every non-continuous joint of q (B, dof) within [lower, upper]."""
        inside = (q >= self.lower) & (q <= self.upper)
        return (inside | self.continuous).all(dim=-1)

    def normalize(self, q: torch.Tensor) -> torch.Tensor:
        """Configurations brought into the robot's range: continuous joints wrapped into
        [-pi, pi), other joints within float32 rounding of a limit (``limit_tolerance``: a few
        float32 ulps of the limit) clamped onto it; values further out are returned as they
        are (and stay invalid).

        ``q: (..., dof)``, any floating dtype, on the robot's device; returns the same shape,
        dtype and device (the limits are compared in q's dtype). Use it on configurations read
        from files (start states, goals) before planning.
        """
        check_tensor(q, "Robot.normalize(q)", floating=True)
        assert isinstance(q, torch.Tensor)
        if q.dim() == 0 or q.shape[-1] != self.dof:
            raise ShapeError(
                f"Robot.normalize(q): expected a floating tensor of shape (..., {self.dof}), "
                f"got {describe(q)}"
            )
        if q.device != self.device:
            raise DeviceError(
                f"Robot.normalize(q): expected a tensor on {self.device} like the robot, got "
                f"{describe(q)}"
            )
        check_finite(q, "Robot.normalize(q)")
        kw = {"dtype": q.dtype, "device": q.device}
        lo64, hi64 = self._f64["lower"], self._f64["upper"]
        lower, upper = torch.as_tensor(lo64, **kw), torch.as_tensor(hi64, **kw)
        tol_lo = torch.as_tensor(limit_tolerance(lo64), **kw)
        tol_hi = torch.as_tensor(limit_tolerance(hi64), **kw)
        low = (q < lower) & (q >= lower - tol_lo)
        high = (q > upper) & (q <= upper + tol_hi)
        out = torch.where(low, lower, torch.where(high, upper, q))
        return torch.where(self.continuous, wrap_angle(q), out)

    def _sample_f64(self, num: int, generator: torch.Generator | None) -> torch.Tensor:
        lo = torch.as_tensor(self._f64["lower"])
        hi = torch.as_tensor(self._f64["upper"])
        u = torch.rand((num, self.dof), generator=generator, dtype=torch.float64)
        return lo + u * (hi - lo)

    def sample(self, num: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``num`` configurations (num, dof) uniform within the limits (continuous: [-pi, pi)).

        Drawn with ``generator`` (on its own device) when given, returned on the robot's device.
        """
        check_positive_int(num, "Robot.sample(num)")
        device = generator.device if generator is not None else self.device
        u = torch.rand((num, self.dof), generator=generator, device=device, dtype=self.dtype)
        return self.lower + u.to(self.device) * (self.upper - self.lower)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None):
        """A copy on ``device`` and/or in floating ``dtype`` (constants rebuilt from float64)."""
        if dtype is not None and not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise InputError(f"Robot.to(dtype): expected a floating torch dtype, got {dtype!r}")
        new = copy.copy(self)
        new.device = torch.device(device) if device is not None else self.device
        new.dtype = dtype if dtype is not None else self.dtype
        new._kin = self._kin.to(new.device, new.dtype)
        new.chain = copy.deepcopy(self.chain).to(dtype=new.dtype, device=new.device)
        new.self_collision_pairs = self.self_collision_pairs.to(new.device)
        new.__dict__.pop("collision_meshes", None)
        if "collision_meshes" in self.__dict__:
            new.__dict__["collision_meshes"] = self.__dict__["collision_meshes"]
        new._materialise()
        return new


def limit_tolerance(limit: np.ndarray | float) -> np.ndarray:
    """How far (rad or m) a value may lie outside a joint limit and still count as on it: a few
    float32 roundings of the limit, so a value stored at the limit in float64 and read back in
    float32 (or the reverse) is clamped onto it rather than rejected."""
    return _LIMIT_ULPS * np.finfo(np.float32).eps * np.maximum(1.0, np.abs(limit))


_LIMIT_ULPS = 4.0


def _snap_joint_value(j: JointInfo, value: float, what: str, clamp: bool = False) -> float:
    """A joint value brought into the joint's range: continuous joints wrapped into [-pi, pi),
    values within :func:`limit_tolerance` of a limit clamped; others raise InputError, or with
    ``clamp`` are clamped too (logged)."""
    if not isinstance(value, (int, float, np.floating, np.integer)) or isinstance(value, bool):
        raise InputError(f"{what}: expected a number for joint {j.name!r}, got {describe(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"{what}: joint {j.name!r} has value {value}; expected a finite number")
    if j.continuous:
        return (value + math.pi) % (2 * math.pi) - math.pi
    lo, hi = j.lower, j.upper
    if lo - limit_tolerance(lo) <= value <= hi + limit_tolerance(hi):
        return min(max(value, lo), hi)
    if clamp:
        held = min(max(value, lo), hi)
        _LOG.warning(
            "%s: joint %r value %s is outside its limits [%s, %s]; held at %s",
            what,
            j.name,
            value,
            lo,
            hi,
            held,
        )
        return held
    raise InputError(f"{what}: joint {j.name!r} has value {value}, outside its limits [{lo}, {hi}]")


def _dof_links(desc: RobotDescription, end_link: str | None) -> list[int]:
    """The links whose joints are independent DOFs: movable, not mimics, and (with
    ``end_link``) on the path from the root to that link."""
    on_path = set(range(len(desc.link_names)))
    if end_link is not None:
        on_path = set()
        k = desc.link_index(end_link, "Robot.from_urdf(end_link)")
        while k >= 0:
            on_path.add(k)
            k = desc.parents[k]
    return [
        i
        for i, j in enumerate(desc.joints)
        if j.kind != "fixed" and j.mimic is None and i in on_path
    ]


def _frozen_values(
    desc: RobotDescription,
    dof_links: list[int],
    given: Mapping[str, float] | None,
    clamp: bool = False,
) -> dict[str, float]:
    """joint name -> value for every movable, non-mimic joint that is not a DOF: ``given[name]``
    (wrapped or clamped into range), else 0 clamped into the joint's limits."""
    what = "Robot(frozen)"
    dofs = set(dof_links)
    frozen_joints = {
        j.name: j
        for i, j in enumerate(desc.joints)
        if j.kind != "fixed" and j.mimic is None and i not in dofs
    }
    given = dict(given or {})
    unknown = sorted(set(given) - set(frozen_joints))
    if unknown:
        raise InputError(
            f"{what}: {', '.join(map(repr, unknown))} are not frozen joints of {desc.name!r}; "
            f"its frozen joints are {', '.join(frozen_joints) or 'none'}"
        )
    out = {}
    for name, j in frozen_joints.items():
        if name in given:
            out[name] = _snap_joint_value(j, given[name], what, clamp)
        else:
            out[name] = 0.0 if j.continuous else min(max(0.0, j.lower), j.upper)
    return out


def _link_drives(
    desc: RobotDescription, dof_links: list[int], frozen: dict[str, float]
) -> list[LinkDrive]:
    """How the joint into each link moves: a DOF, a mimic of one, or a constant."""
    joint_index = {j.name: i for i, j in enumerate(desc.joints) if j.name}
    dof_of_link = {link: k for k, link in enumerate(dof_links)}
    drives: list[LinkDrive] = []
    for i, j in enumerate(desc.joints):
        if j.kind == "fixed":
            drives.append(LinkDrive("fixed", -1))
        elif j.mimic is not None:
            leader, mult, off = j.mimic
            leader_link = joint_index[leader]
            if leader_link in dof_of_link:
                drives.append(LinkDrive(j.kind, dof_of_link[leader_link], mult, off))
            else:
                drives.append(LinkDrive(j.kind, -1, 1.0, mult * frozen[leader] + off))
        elif i in dof_of_link:
            drives.append(LinkDrive(j.kind, dof_of_link[i]))
        else:
            drives.append(LinkDrive(j.kind, -1, 1.0, frozen[j.name]))
    return drives


def _pk_joint_map(
    desc: RobotDescription, drives: list[LinkDrive], dof: int
) -> tuple[np.ndarray, np.ndarray]:
    """(M, c) with pytorch-kinematics' joint vector ``(B, n_pk) = q @ M.T + c``."""
    link_of_joint = {j.name: i for i, j in enumerate(desc.joints) if j.name}
    M = np.zeros((len(desc.pk_joint_names), dof))
    c = np.zeros(len(desc.pk_joint_names))
    for r, name in enumerate(desc.pk_joint_names):
        d = drives[link_of_joint[name]]
        if d.dof >= 0:
            M[r, d.dof] = d.mult
        c[r] = d.offset
    return M, c


def _kinematic_model(desc, drives, sphere_links, rows) -> KinematicModel:
    return KinematicModel(
        desc.parents,
        [j.axis for j in desc.joints],
        [j.origin for j in desc.joints],
        drives,
        sphere_links,
        rows[:, :3],
        rows[:, 3],
    )


def _sphere_table(
    desc: RobotDescription, sphere_model: Mapping[str, np.ndarray], drives: list[LinkDrive]
) -> tuple[np.ndarray, np.ndarray]:
    """(S,) link of each sphere and (S, 4) rows, in the order the kinematic model needs."""
    links, rows = [], []
    for link, spheres in sphere_model.items():
        k = desc.link_index(link, "Robot(spheres)")
        spheres = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
        links.extend([k] * len(spheres))
        rows.append(spheres)
    sphere_links = np.asarray(links, dtype=np.int64)
    rows_all = np.concatenate(rows) if rows else np.zeros((0, 4))
    probe = _kinematic_model(desc, drives, np.zeros(0, dtype=np.int64), np.zeros((0, 4)))
    order = probe.sphere_order(sphere_links)
    return sphere_links[order], rows_all[order]


def _auto_spheres(desc: RobotDescription, fit_config: Any) -> dict[str, np.ndarray]:
    """Sphere primitives as given; every other collision geometry fitted, per link."""
    model = {}
    for link, geoms in desc.collisions.items():
        rows = []
        other: list[Geometry] = []
        for g in geoms:
            if g.kind == "sphere":
                rows.append(np.array([[*g.origin[:3, 3], g.size[0]]]))
            else:
                other.append(g)
        if other:
            from torchplan.robot._fit import fit_spheres

            meshes = [geometry_mesh(g, link, "Robot.from_urdf(spheres='auto')") for g in other]
            import trimesh

            mesh = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
            rows.append(fit_spheres(mesh, fit_config).spheres)
        model[link] = np.concatenate(rows)
    return model
