"""Small robot packages written in code, each reproducing a way shipped URDF/SRDF/sphere files
differ from what a planner would like: a 6-DOF arm whose gripper spheres overlap the arm across
a fixed mount, an SRDF written for a variant of a robot, a mobile manipulator with continuous
joints and joints outside its planning chain."""

from __future__ import annotations

import math


def _revolute(name, parent, child, xyz, axis="0 0 1", lower=-3.0, upper=3.0):
    return (
        f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}"/><axis xyz="{axis}"/>'
        f'<limit lower="{lower}" upper="{upper}" effort="1" velocity="1"/></joint>'
    )


def _fixed(name, parent, child, xyz):
    return (
        f'<joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}"/></joint>'
    )


ARM_LINKS = ["base", "link1", "link2", "link3", "link4", "link5", "link6"]
GRIPPER_LINKS = ["flange", "gripper_base", "finger_left", "finger_right"]


def arm6_urdf() -> str:
    """A 6-DOF arm (z, y, y, z, y, z axes, 0.3 m links straight up at q = 0) with a gripper
    mounted by a chain of fixed joints: link6 -> flange -> gripper_base -> two fingers."""
    axes = ["0 0 1", "0 1 0", "0 1 0", "0 0 1", "0 1 0", "0 0 1"]
    parts = ['<robot name="arm6">']
    parts += [f'<link name="{name}"/>' for name in ARM_LINKS + GRIPPER_LINKS]
    for i, axis in enumerate(axes):
        xyz = "0 0 0.1" if i == 0 else "0 0 0.3"
        parts.append(_revolute(f"joint{i + 1}", ARM_LINKS[i], ARM_LINKS[i + 1], xyz, axis))
    parts.append(_fixed("flange_mount", "link6", "flange", "0 0 0.05"))
    parts.append(_fixed("gripper_mount", "flange", "gripper_base", "0 0 0.01"))
    parts.append(_fixed("finger_left_mount", "gripper_base", "finger_left", "0 0.03 0.05"))
    parts.append(_fixed("finger_right_mount", "gripper_base", "finger_right", "0 -0.03 0.05"))
    parts.append("</robot>")
    return "\n".join(parts)


# Spheres on the axes of the links. link5's top sphere and the gripper base's sphere are 68 mm
# apart on joint6's axis with radii summing to 80 mm: they overlap by 12 mm in every
# configuration, across one moving joint (joint6) and two fixed ones.
ARM6_SPHERES = {
    "base": [[0.0, 0.0, 0.05, 0.06]],
    "link1": [[0.0, 0.0, 0.1, 0.05], [0.0, 0.0, 0.25, 0.05]],
    "link2": [[0.0, 0.0, 0.1, 0.04], [0.0, 0.0, 0.2, 0.04]],
    "link3": [[0.0, 0.0, 0.1, 0.04], [0.0, 0.0, 0.2, 0.04]],
    "link4": [[0.0, 0.0, 0.1, 0.04], [0.0, 0.0, 0.2, 0.04]],
    "link5": [[0.0, 0.0, 0.1, 0.04], [0.0, 0.0, 0.24, 0.04]],
    "link6": [[0.0, 0.0, 0.0, 0.035]],
    "gripper_base": [[0.0, 0.0, -0.052, 0.04]],  # 0.3 + 0.05 + 0.01 - 0.052 - 0.24 = 0.068
    "finger_left": [[0.0, 0.0, 0.02, 0.012]],
    "finger_right": [[0.0, 0.0, 0.02, 0.012]],
}

# What a hand-written SRDF often lists: each link with its parent link, the gripper with its
# mount, but not link5 with the gripper.
ARM6_SRDF = """<?xml version="1.0"?>
<robot name="arm6">
  <group name="arm"><chain base_link="base" tip_link="gripper_base"/></group>
  <disable_collisions link1="base" link2="link1" reason="Adjacent"/>
  <disable_collisions link1="link1" link2="link2" reason="Adjacent"/>
  <disable_collisions link1="link2" link2="link3" reason="Adjacent"/>
  <disable_collisions link1="link3" link2="link4" reason="Adjacent"/>
  <disable_collisions link1="link4" link2="link5" reason="Adjacent"/>
  <disable_collisions link1="link5" link2="link6" reason="Adjacent"/>
  <disable_collisions link1="link6" link2="gripper_base" reason="Adjacent"/>
  <disable_collisions link1="gripper_base" link2="finger_left" reason="Adjacent"/>
  <disable_collisions link1="gripper_base" link2="finger_right" reason="Adjacent"/>
  <disable_collisions link1="link4" link2="link6" reason="Never"/>
  <disable_collisions link1="link4" link2="gripper_base" reason="Never"/>
</robot>
"""

# The same SRDF for a variant of the arm with a camera: the camera link is not in this URDF.
ARM6_SRDF_WITH_CAMERA = ARM6_SRDF.replace(
    "</robot>",
    '  <disable_collisions link1="link6" link2="wrist_camera" reason="Adjacent"/>\n'
    '  <disable_collisions link1="link5" link2="gripper_base" reason="Default"/>\n'
    "</robot>",
)


MOBILE_GROUP_END = "gripper"
MOBILE_FROZEN = ["head_pan", "head_tilt", "wheel_left", "wheel_right"]


def mobile_urdf() -> str:
    """A mobile manipulator-like tree: a planar base (x, y prismatic, a continuous yaw), a
    torso lift, a 3-joint arm ending in a continuous wrist roll and a fixed gripper, and, off
    the arm's chain, a pan-tilt head and two continuous wheels."""
    links = [
        "world", "base_x", "base_y", "base_link", "torso", "shoulder", "upper_arm", "forearm",
        "wrist", "gripper", "head_pan_link", "head", "wheel_left_link", "wheel_right_link",
    ]  # fmt: skip
    parts = ['<robot name="mobile">'] + [f'<link name="{name}"/>' for name in links]

    def joint(name, kind, parent, child, xyz, axis, limits=None):
        limit = ""
        if limits is not None:
            limit = f'<limit lower="{limits[0]}" upper="{limits[1]}" effort="1" velocity="1"/>'
        elif kind == "continuous":
            limit = '<limit effort="1" velocity="1"/>'
        parts.append(
            f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}"/><axis xyz="{axis}"/>{limit}</joint>'
        )

    joint("base_x_joint", "prismatic", "world", "base_x", "0 0 0", "1 0 0", (-5, 5))
    joint("base_y_joint", "prismatic", "base_x", "base_y", "0 0 0", "0 1 0", (-5, 5))
    joint("base_theta_joint", "continuous", "base_y", "base_link", "0 0 0.1", "0 0 1")
    joint("torso_lift", "prismatic", "base_link", "torso", "0 0 0.3", "0 0 1", (0, 0.4))
    joint("shoulder_pan", "revolute", "torso", "shoulder", "0.1 0 0.4", "0 0 1", (-1.6, 1.6))
    joint("shoulder_lift", "revolute", "shoulder", "upper_arm", "0.1 0 0", "0 1 0", (-1.2, 1.5))
    joint("elbow", "revolute", "upper_arm", "forearm", "0.35 0 0", "0 1 0", (-2.2, 2.2))
    joint("wrist_roll", "continuous", "forearm", "wrist", "0.3 0 0", "1 0 0")
    parts.append(_fixed("gripper_mount", "wrist", "gripper", "0.08 0 0"))
    joint("head_pan", "revolute", "torso", "head_pan_link", "0 0 0.6", "0 0 1", (-1.5, 1.5))
    joint("head_tilt", "revolute", "head_pan_link", "head", "0.05 0 0.05", "0 1 0", (-0.8, 1.4))
    joint("wheel_left", "continuous", "base_link", "wheel_left_link", "0 0.25 -0.05", "0 1 0")
    joint("wheel_right", "continuous", "base_link", "wheel_right_link", "0 -0.25 -0.05", "0 1 0")
    parts.append("</robot>")
    return "\n".join(parts)


MOBILE_SPHERES = {
    "base_link": [[0.0, 0.0, 0.1, 0.3]],
    "torso": [[0.0, 0.0, 0.2, 0.12], [0.0, 0.0, 0.45, 0.12]],
    "upper_arm": [[0.15, 0.0, 0.0, 0.05], [0.3, 0.0, 0.0, 0.05]],
    "forearm": [[0.1, 0.0, 0.0, 0.045], [0.25, 0.0, 0.0, 0.045]],
    "gripper": [[0.0, 0.0, 0.0, 0.04], [0.06, 0.0, 0.0, 0.03]],
    "head": [[0.1, 0.0, 0.0, 0.08]],
    "wheel_left_link": [[0.0, 0.0, 0.0, 0.08]],
    "wheel_right_link": [[0.0, 0.0, 0.0, 0.08]],
}


def f32(value: float) -> float:
    """``value`` rounded to float32 and back, as a request stored by a float32 pipeline."""
    import numpy as np

    return float(np.float32(value))


PI32 = f32(math.pi)  # 3.1415927410125732 > math.pi


def mobile_request_yaml(start: dict[str, float], goal: dict[str, float]) -> str:
    names = ", ".join(start)
    positions = ", ".join(repr(v) for v in start.values())
    constraints = "\n".join(
        f"      - joint_name: {name}\n        position: {value!r}" for name, value in goal.items()
    )
    return (
        "group_name: arm_with_base\n"
        "goal_constraints:\n"
        "  - joint_constraints:\n"
        f"{constraints}\n"
        "start_state:\n"
        "  joint_state:\n"
        f"    name: [{names}]\n"
        f"    position: [{positions}]\n"
    )


SCENE_YAML = """name: far_box
world:
  collision_objects:
    - id: Box
      primitive_poses:
        - position: [4.0, 4.0, 0.5]
          orientation: [0, 0, 0, 1]
      primitives:
        - type: box
          dimensions: [0.2, 0.2, 0.2]
"""
