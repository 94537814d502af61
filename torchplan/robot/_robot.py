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
import os
from collections.abc import Mapping
from functools import cached_property
from typing import Any

import numpy as np
import torch

from torchplan.errors import (
    DeviceError,
    DTypeError,
    InputError,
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

__all__ = ["Robot"]

SphereSource = str | os.PathLike | Mapping[str, Any] | None


class Robot:
    """A robot for batched collision checking: kinematics, spheres, self-collision pairs.

    Build one with :meth:`from_urdf`, :meth:`builtin` or :meth:`free_flyer`.

    Attributes:
        name: the robot's name.
        dof: number of independent joints (fixed, mimic and frozen joints excluded).
        joint_names: (dof,) names, the column order of ``q``.
        lower, upper: (dof,) limits (rad or m); ``-pi, pi`` for continuous joints.
        continuous: (dof,) bool, True for wrap-around joints (no limits).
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
        srdf_disabled: list[tuple[str, str]] | None = None,
        self_collision_samples: int = 10_000,
        seed: int = 0,
        is_free_flyer: bool = False,
        collision_meshes: dict | None = None,
    ):
        desc = description
        self.name = desc.name
        self.is_free_flyer = is_free_flyer
        self._desc = desc
        self._given_meshes = collision_meshes
        self.link_names = list(desc.link_names)
        L = len(self.link_names)

        # --- which joints are independent DOFs -------------------------------------------------
        on_path = set(range(L))
        if end_link is not None:
            end = desc.link_index(end_link, "Robot.from_urdf(end_link)")
            on_path = set()
            k = end
            while k >= 0:
                on_path.add(k)
                k = desc.parents[k]
        joint_index = {j.name: i for i, j in enumerate(desc.joints) if j.name}
        dof_links = [
            i
            for i, j in enumerate(desc.joints)
            if j.kind != "fixed" and j.mimic is None and i in on_path
        ]
        self.joint_names = [desc.joints[i].name for i in dof_links]
        self.dof = len(self.joint_names)
        dof_of_link = {link: k for k, link in enumerate(dof_links)}

        def frozen_value(j: JointInfo) -> float:
            return min(max(0.0, j.lower), j.upper)

        drives: list[LinkDrive] = []
        for i, j in enumerate(desc.joints):
            if j.kind == "fixed":
                drives.append(LinkDrive("fixed", -1))
            elif j.mimic is not None:
                leader_link = joint_index[j.mimic[0]]
                _, mult, off = j.mimic
                if leader_link in dof_of_link:
                    drives.append(LinkDrive(j.kind, dof_of_link[leader_link], mult, off))
                else:
                    value = mult * frozen_value(desc.joints[leader_link]) + off
                    drives.append(LinkDrive(j.kind, -1, 1.0, value))
            elif i in dof_of_link:
                drives.append(LinkDrive(j.kind, dof_of_link[i]))
            else:
                drives.append(LinkDrive(j.kind, -1, 1.0, frozen_value(j)))
        self._drives = drives

        # q (B, dof) -> pytorch-kinematics' joint vector (B, n_pk) = q @ M.T + c
        link_of_joint = {j.name: i for i, j in enumerate(desc.joints) if j.name}
        M = np.zeros((len(desc.pk_joint_names), self.dof))
        c = np.zeros(len(desc.pk_joint_names))
        for r, name in enumerate(desc.pk_joint_names):
            d = drives[link_of_joint[name]]
            if d.dof >= 0:
                M[r, d.dof] = d.mult
                c[r] = d.offset
            else:
                c[r] = d.offset
        self._f64: dict[str, np.ndarray] = {
            "pk_M": M,
            "pk_c": c,
            "lower": np.array([desc.joints[i].lower for i in dof_links], dtype=np.float64),
            "upper": np.array([desc.joints[i].upper for i in dof_links], dtype=np.float64),
        }
        self._continuous = [desc.joints[i].continuous for i in dof_links]

        # --- spheres ---------------------------------------------------------------------------
        links, rows = [], []
        for link, spheres in sphere_model.items():
            k = desc.link_index(link, "Robot(spheres)")
            spheres = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
            links.extend([k] * len(spheres))
            rows.append(spheres)
        sphere_links = np.asarray(links, dtype=np.int64)
        rows_all = np.concatenate(rows) if rows else np.zeros((0, 4))
        probe = KinematicModel(
            desc.parents,
            [j.axis for j in desc.joints],
            [j.origin for j in desc.joints],
            drives,
            np.zeros(0, dtype=np.int64),
            np.zeros((0, 3)),
            np.zeros(0),
        )
        order = probe.sphere_order(sphere_links)
        sphere_links, rows_all = sphere_links[order], rows_all[order]
        self._f64["spheres_local"] = rows_all
        self._sphere_links_np = sphere_links
        self._kin = KinematicModel(
            desc.parents,
            [j.axis for j in desc.joints],
            [j.origin for j in desc.joints],
            drives,
            sphere_links,
            rows_all[:, :3],
            rows_all[:, 3],
        )
        self.device = torch.device("cpu")
        self.dtype = torch.float32
        self.chain = desc.chain
        self._materialise()

        # --- self-collision --------------------------------------------------------------------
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
                ``self_collision_samples`` random configurations are skipped.
            end_link: plan for the joints from the root to this link only; other movable joints
                are frozen at 0 (clamped into their limits). All links keep their spheres.
            package_dirs: ``{package name: folder}`` for ``package://`` mesh paths.
            fit_config: a ``SphereFitConfig`` for ``"auto"``.
            self_collision_samples, seed: the sampling of the self-collision rule.

        Raises:
            URDFError: missing or unparsable URDF/SRDF, unsupported joints.
            MeshError: a collision mesh needed for fitting is missing or unreadable.
            UnknownLinkError: ``spheres``, ``srdf`` or ``end_link`` names an unknown link.
            SphereSpecError: a malformed sphere file.
        """
        desc = parse_urdf(path, package_dirs=package_dirs)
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
