"""Free-flying rigid bodies (the paper's piano and helicopter): a 6-DOF pytorch-kinematics chain.

``q = (x, y, z, yaw, pitch, roll)``: prismatic x, y, z, then revolute z, y, x, so the body's
pose is ``Trans(x, y, z) @ Rz(yaw) @ Ry(pitch) @ Rx(roll)``. yaw and roll are continuous
(wrap-around, sampled in [-pi, pi)); pitch is limited to [-pi/2, pi/2], which with the two
full turns reaches every orientation.
"""

from __future__ import annotations

import math
import os

import numpy as np
import torch

from torchplan.errors import InputError, SphereSpecError, describe
from torchplan.robot._urdf import JointInfo, RobotDescription

__all__ = ["FREE_FLYER_JOINTS", "free_flyer"]

# (joint name, child link, kind, axis)
FREE_FLYER_JOINTS = [
    ("x", "slide_x", "prismatic", (1.0, 0.0, 0.0)),
    ("y", "slide_y", "prismatic", (0.0, 1.0, 0.0)),
    ("z", "slide_z", "prismatic", (0.0, 0.0, 1.0)),
    ("yaw", "turn_yaw", "revolute", (0.0, 0.0, 1.0)),
    ("pitch", "turn_pitch", "revolute", (0.0, 1.0, 0.0)),
    ("roll", "body", "revolute", (1.0, 0.0, 0.0)),
]


def _chain():
    """The pytorch-kinematics chain world -> slide_x -> ... -> body, built frame by frame."""
    import pytorch_kinematics as pk
    from pytorch_kinematics.frame import Frame, Joint, Link

    root = Frame("world", link=Link("world"), joint=Joint())
    parent = root
    for name, child, kind, axis in FREE_FLYER_JOINTS:
        frame = Frame(child, link=Link(child), joint=Joint(name, joint_type=kind, axis=axis))
        parent.children = [frame]
        parent = frame
    return pk.Chain(root)


def _bounds(bounds) -> np.ndarray:
    try:
        b = np.asarray(
            bounds.detach().cpu() if isinstance(bounds, torch.Tensor) else bounds,
            dtype=np.float64,
        )
    except (TypeError, ValueError):
        raise InputError(
            f"Robot.free_flyer(bounds): expected (2, 3) [[x_min, y_min, z_min], "
            f"[x_max, y_max, z_max]], got {describe(bounds)}"
        ) from None
    if b.shape != (2, 3) or not np.isfinite(b).all() or (b[0] > b[1]).any():
        raise InputError(
            "Robot.free_flyer(bounds): expected finite (2, 3) [[x_min, y_min, z_min], "
            f"[x_max, y_max, z_max]] with min <= max, got {b.tolist() if b.size < 20 else b.shape}"
        )
    return b


def free_flyer(cls, mesh_or_spheres, bounds, *, fit_config=None, name="free_flyer"):
    """See :meth:`torchplan.robot.Robot.free_flyer`."""
    import trimesh

    b = _bounds(bounds)
    mesh = None
    if isinstance(mesh_or_spheres, (str, os.PathLike)):
        try:
            mesh = trimesh.load(mesh_or_spheres, force="mesh")
        except Exception as exc:
            raise InputError(
                f"Robot.free_flyer(mesh_or_spheres): cannot read mesh {str(mesh_or_spheres)!r}: "
                f"{exc}"
            ) from exc
    elif isinstance(mesh_or_spheres, trimesh.Trimesh):
        mesh = mesh_or_spheres
    if mesh is not None:
        from torchplan.robot._fit import fit_spheres

        spheres = fit_spheres(mesh, fit_config).spheres
    else:
        try:
            raw = mesh_or_spheres
            if isinstance(raw, torch.Tensor):
                raw = raw.detach().cpu()
            spheres = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError):
            spheres = None
        if spheres is None or spheres.ndim != 2 or spheres.shape[1] != 4 or len(spheres) == 0:
            raise SphereSpecError(
                "Robot.free_flyer(mesh_or_spheres): expected a trimesh.Trimesh, a mesh file, or "
                f"(S, 4) spheres (x, y, z, r); got {describe(mesh_or_spheres)}"
            )
        if not np.isfinite(spheres).all() or (spheres[:, 3] <= 0).any():
            raise SphereSpecError(
                "Robot.free_flyer(mesh_or_spheres): spheres must be finite with radius > 0"
            )

    limits = [
        (b[0, 0], b[1, 0], False),
        (b[0, 1], b[1, 1], False),
        (b[0, 2], b[1, 2], False),
        (-math.pi, math.pi, True),
        (-math.pi / 2, math.pi / 2, False),
        (-math.pi, math.pi, True),
    ]
    joints = [JointInfo("", "fixed", np.array([0.0, 0.0, 1.0]), np.eye(4))]
    for (jname, _, kind, axis), (lo, hi, cont) in zip(FREE_FLYER_JOINTS, limits):
        joints.append(
            JointInfo(jname, kind, np.asarray(axis), np.eye(4), float(lo), float(hi), cont)
        )
    chain = _chain()
    link_names = ["world"] + [child for _, child, _, _ in FREE_FLYER_JOINTS]
    assert [chain.idx_to_frame[i] for i in range(len(link_names))] == link_names
    desc = RobotDescription(
        name=name,
        source="free_flyer",
        chain=chain,
        link_names=link_names,
        parents=[-1, 0, 1, 2, 3, 4, 5],
        joints=joints,
        pk_joint_names=list(chain.get_joint_parameter_names()),
    )
    meshes = {"body": mesh} if mesh is not None else {}
    return cls(desc, {"body": spheres}, is_free_flyer=True, collision_meshes=meshes)
