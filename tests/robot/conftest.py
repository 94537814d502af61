"""Fixtures of the robot tests: the shared Panda files, loaded robots, a small toy URDF."""

from __future__ import annotations

import pytest

from torchplan.robot import Robot

# A toy robot exercising what the Panda does not: a prismatic joint, a continuous joint, a mimic
# joint, primitive collision geometry (box, cylinder, sphere), an axis not along z, a branch.
TOY_URDF = """<?xml version="1.0"?>
<robot name="toy">
  <link name="base">
    <collision><origin xyz="0 0 0.05"/><geometry><box size="0.2 0.2 0.1"/></geometry></collision>
  </link>
  <link name="slider">
    <collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision>
  </link>
  <link name="arm">
    <collision>
      <origin xyz="0.15 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.03" length="0.3"/></geometry>
    </collision>
  </link>
  <link name="tip">
    <collision><origin xyz="0.02 0 0"/><geometry><sphere radius="0.04"/></geometry></collision>
  </link>
  <link name="follower">
    <collision><geometry><box size="0.04 0.04 0.04"/></geometry></collision>
  </link>
  <link name="marker"/>
  <joint name="lift" type="prismatic">
    <parent link="base"/><child link="slider"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 0 1"/>
    <limit lower="-0.1" upper="0.3" effort="1" velocity="1"/>
  </joint>
  <joint name="spin" type="continuous">
    <parent link="slider"/><child link="arm"/>
    <origin xyz="0 0 0.1" rpy="0.3 0 0"/><axis xyz="0 1 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="wrist" type="revolute">
    <parent link="arm"/><child link="tip"/>
    <origin xyz="0.3 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="1"/>
  </joint>
  <joint name="wrist_copy" type="revolute">
    <parent link="arm"/><child link="follower"/>
    <origin xyz="0.2 0.05 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
    <mimic joint="wrist" multiplier="-2" offset="0.1"/>
  </joint>
  <joint name="mark" type="fixed">
    <parent link="tip"/><child link="marker"/><origin xyz="0.05 0 0" rpy="0 0 0.5"/>
  </joint>
</robot>
"""


@pytest.fixture(scope="session")
def panda_dir(shared):
    return shared / "data" / "robots" / "panda"


@pytest.fixture(scope="session")
def panda_published(panda_dir) -> Robot:
    """The shared Panda with the published 59-sphere model and the SRDF."""
    return Robot.from_urdf(
        panda_dir / "panda.urdf",
        spheres=panda_dir / "panda_spherized.urdf",
        srdf=panda_dir / "panda.srdf",
    )


@pytest.fixture(scope="session")
def builtin_panda() -> Robot:
    return Robot.builtin("panda")


@pytest.fixture()
def toy_urdf(tmp_path):
    path = tmp_path / "toy.urdf"
    path.write_text(TOY_URDF)
    return path


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Fitted spheres go to a cache private to this test session, not the user's."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TORCHPLAN_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield
