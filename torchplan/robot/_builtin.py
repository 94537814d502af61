"""Robots that ship with torchplan: their kinematics written here, their spheres in ``data/``.

``panda``: the Franka Emika Panda. The joint frames are Franka's published Denavit-Hartenberg
parameters (modified/Craig convention: ``T = RotX(alpha) TransX(a) RotZ(theta) TransZ(d)``) and
the joint limits Franka's published ranges; the hand sits on the flange turned -45 degrees about
z, its fingers 0.0584 m above it, fixed 0.065 m to each side (the opening of the
MotionBenchMaker Panda), the grasp point at Franka's TCP offset 0.1034 m. Link names and frames
are those of the usual ``panda_*`` URDFs, so sphere and SRDF files written for those apply.
The spheres (``robot/assets/panda_spheres.yml``, 116) were fitted by ``torchplan spherize`` to the
collision meshes of the MotionBenchMaker Panda; no mesh ships with the package. The wrist and
gripper links (link5 to the fingers) are fitted tighter (``--link-offset`` 15 mm instead of
30 mm): they come closest to grasped objects, and with 59 spheres of the looser fit a quarter of
the MotionBenchMaker grasp goals, free for the meshes, read as collisions (262 of 350 problems
with a valid start and goal, against 342 now), for about 1.5x the collision cost.
"""

from __future__ import annotations

import math
from importlib import resources

__all__ = ["BUILTINS", "load_builtin", "panda_urdf"]

# Franka Emika Panda, per joint: (a, d, alpha, lower, upper); a, d in m, angles in rad
_PANDA_DH = [
    (0.0, 0.333, 0.0, -2.8973, 2.8973),
    (0.0, 0.0, -math.pi / 2, -1.7628, 1.7628),
    (0.0, 0.316, math.pi / 2, -2.8973, 2.8973),
    (0.0825, 0.0, math.pi / 2, -3.0718, -0.0698),
    (-0.0825, 0.384, -math.pi / 2, -2.8973, 2.8973),
    (0.0, 0.0, math.pi / 2, -0.0175, 3.7525),
    (0.088, 0.0, math.pi / 2, -2.8973, 2.8973),
]
_PANDA_FLANGE_D = 0.107
_PANDA_HAND_YAW = -math.pi / 4
_PANDA_FINGER_Z = 0.0584
_PANDA_FINGER_Y = 0.065
_PANDA_TCP_Z = 0.1034


def _origin(xyz, rpy=(0.0, 0.0, 0.0)) -> str:
    f = " ".join(f"{v:.12g}" for v in xyz)
    g = " ".join(f"{v:.12g}" for v in rpy)
    return f'<origin xyz="{f}" rpy="{g}"/>'


def panda_urdf() -> str:
    """The built-in Panda as URDF XML (no geometry: its spheres come from the sphere file)."""
    links = [f"panda_link{i}" for i in range(9)] + [
        "panda_hand",
        "panda_leftfinger",
        "panda_rightfinger",
        "panda_grasptarget",
    ]
    parts = ['<robot name="panda">']
    parts += [f'  <link name="{name}"/>' for name in links]
    for i, (a, d, alpha, lower, upper) in enumerate(_PANDA_DH, start=1):
        # RotX(alpha) TransX(a) TransZ(d): translation RotX(alpha) @ (a, 0, d), then roll alpha
        xyz = (a, -d * math.sin(alpha), d * math.cos(alpha))
        parts.append(
            f'  <joint name="panda_joint{i}" type="revolute">'
            f'<parent link="panda_link{i - 1}"/><child link="panda_link{i}"/>'
            f'{_origin(xyz, (alpha, 0.0, 0.0))}<axis xyz="0 0 1"/>'
            f'<limit lower="{lower}" upper="{upper}" effort="1" velocity="1"/></joint>'
        )

    def fixed(name, parent, child, xyz, rpy=(0.0, 0.0, 0.0)):
        parts.append(
            f'  <joint name="{name}" type="fixed"><parent link="{parent}"/>'
            f'<child link="{child}"/>{_origin(xyz, rpy)}</joint>'
        )

    fixed("panda_joint8", "panda_link7", "panda_link8", (0.0, 0.0, _PANDA_FLANGE_D))
    fixed("panda_hand_joint", "panda_link8", "panda_hand", (0, 0, 0), (0, 0, _PANDA_HAND_YAW))
    fixed(
        "panda_finger_joint1",
        "panda_hand",
        "panda_leftfinger",
        (0.0, _PANDA_FINGER_Y, _PANDA_FINGER_Z),
    )
    fixed(
        "panda_finger_joint2",
        "panda_hand",
        "panda_rightfinger",
        (0.0, -_PANDA_FINGER_Y, _PANDA_FINGER_Z),
    )
    fixed("panda_grasptarget_hand", "panda_hand", "panda_grasptarget", (0.0, 0.0, _PANDA_TCP_Z))
    parts.append("</robot>")
    return "\n".join(parts)


BUILTINS = {"panda": (panda_urdf, "panda_spheres.yml")}


def builtin_sphere_file(name: str):
    """The packaged sphere file of a built-in robot (a path-like resource)."""
    return resources.files("torchplan.robot").joinpath("assets", BUILTINS[name][1])


def load_builtin(cls, name: str):
    """Build the built-in robot ``name`` as a ``cls`` (a Robot)."""
    from torchplan.robot._spheres import read_sphere_yaml
    from torchplan.robot._urdf import parse_urdf

    make_urdf, _ = BUILTINS[name]
    desc = parse_urdf(make_urdf(), what=f"Robot.builtin({name!r})")
    desc.source = f"builtin:{name}"
    with resources.as_file(builtin_sphere_file(name)) as path:
        spheres = read_sphere_yaml(path)
    return cls(desc, spheres)
