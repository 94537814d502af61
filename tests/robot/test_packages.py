"""Robot packages as they ship (URDF + sphere model + MoveIt SRDF): fixed-joint bodies,
always-colliding pairs, SRDFs naming other variants' links, continuous joints at +-pi in
float32, joints outside the planning chain held at the start state."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
import torch

import torchplan as tp
from torchplan.errors import InputError
from torchplan.scenes import load_mbm

from .packages import (
    ARM6_SPHERES,
    ARM6_SRDF,
    ARM6_SRDF_WITH_CAMERA,
    MOBILE_FROZEN,
    MOBILE_GROUP_END,
    MOBILE_SPHERES,
    PI32,
    SCENE_YAML,
    arm6_urdf,
    f32,
    mobile_request_yaml,
    mobile_urdf,
)


def _valid_fraction(robot: tp.Robot, n: int = 2000) -> float:
    checker = tp.CollisionChecker(robot, tp.World())
    q = robot.sample(n, torch.Generator().manual_seed(1))
    return float(checker.is_valid(q).float().mean())


def _skipped(robot: tp.Robot) -> dict[tuple[str, str], str]:
    return {tuple(sorted(k)): v for k, v in robot.self_collision.skipped.items()}


@pytest.fixture()
def arm6_srdf(tmp_path):
    path = tmp_path / "arm6.srdf"
    path.write_text(ARM6_SRDF)
    return path


def test_fixed_joint_chain_is_one_body_for_adjacency():
    robot = tp.Robot.from_urdf(arm6_urdf(), spheres=ARM6_SPHERES)
    skipped = _skipped(robot)
    # rigid across one fixed joint and across a chain of them
    assert skipped[("gripper_base", "link6")] == "rigid"
    assert skipped[("finger_left", "link6")] == "rigid"
    assert skipped[("finger_left", "finger_right")] == "rigid"
    # the gripper is fixed to link6, so it is adjacent to link5 as link6 is
    assert skipped[("link5", "link6")] == "adjacent"
    assert skipped[("gripper_base", "link5")] == "adjacent"
    assert skipped[("finger_right", "link5")] == "adjacent"
    # but not to link4, two moving joints away
    assert skipped.get(("gripper_base", "link4")) != "adjacent"
    assert robot.self_collision.skipped_for("always") == []
    checker = tp.CollisionChecker(robot, tp.World())
    assert bool(checker.is_valid(torch.zeros(1, robot.dof)))
    assert _valid_fraction(robot) > 0.5


def test_srdf_missing_an_always_colliding_pair(arm6_srdf, caplog):
    with caplog.at_level(logging.WARNING, logger="torchplan"):
        with pytest.warns(UserWarning, match="link5-gripper_base"):
            robot = tp.Robot.from_urdf(arm6_urdf(), spheres=ARM6_SPHERES, srdf=arm6_srdf)
    assert any("link5-gripper_base" in r.getMessage() for r in caplog.records)
    skipped = _skipped(robot)
    assert skipped[("gripper_base", "link5")] == "always"
    assert skipped[("link5", "link6")] == "srdf"
    assert robot.self_collision.contact_fraction[("link5", "gripper_base")] == 1.0
    # pairs the SRDF does not list and that only sometimes touch are still checked
    assert ("link2", "link4") in {tuple(sorted(p)) for p in robot.self_collision.link_pairs}
    checker = tp.CollisionChecker(robot, tp.World())
    assert bool(checker.is_valid(torch.zeros(1, robot.dof)))
    assert _valid_fraction(robot) > 0.5


def test_srdf_naming_a_link_the_urdf_lacks(tmp_path, caplog):
    srdf = tmp_path / "arm6_camera.srdf"
    srdf.write_text(ARM6_SRDF_WITH_CAMERA)
    with caplog.at_level(logging.WARNING, logger="torchplan"):
        with pytest.warns(UserWarning, match="wrist_camera"):
            robot = tp.Robot.from_urdf(arm6_urdf(), spheres=ARM6_SPHERES, srdf=srdf)
    assert any("wrist_camera" in r.getMessage() for r in caplog.records)
    skipped = _skipped(robot)
    # the entries naming known links still apply
    assert skipped[("gripper_base", "link5")] == "srdf"
    assert skipped[("link4", "link6")] == "srdf"
    assert _valid_fraction(robot) > 0.5


def test_srdf_entry_without_links_is_an_error(tmp_path):
    srdf = tmp_path / "bad.srdf"
    srdf.write_text('<robot name="arm6"><disable_collisions link1="link1"/></robot>')
    with pytest.raises(tp.robot.URDFError, match="link1 and link2"):
        tp.Robot.from_urdf(arm6_urdf(), spheres=ARM6_SPHERES, srdf=srdf)


@pytest.fixture(scope="module")
def mobile() -> tp.Robot:
    return tp.Robot.from_urdf(mobile_urdf(), spheres=MOBILE_SPHERES, end_link=MOBILE_GROUP_END)


def test_mobile_chain_and_frozen_joints(mobile):
    assert mobile.dof == 8
    assert sorted(mobile.frozen_joints) == sorted(MOBILE_FROZEN)
    assert all(v == 0.0 for v in mobile.frozen_joints.values())
    cont = dict(zip(mobile.joint_names, mobile.continuous.tolist()))
    assert cont["base_theta_joint"] and cont["wrist_roll"] and not cont["elbow"]


def test_continuous_joints_at_pi_in_float32(mobile):
    """Requests store +-pi; read back in float32 they lie just outside [-pi, pi]."""
    names = mobile.joint_names
    q = torch.zeros(4, mobile.dof)
    q[:, names.index("torso_lift")] = 0.2
    q[:, names.index("base_theta_joint")] = torch.tensor([PI32, -PI32, 7.5, -20.0])
    q[:, names.index("wrist_roll")] = torch.tensor([-PI32, PI32, 1e3, 4.0])
    assert PI32 > math.pi
    fixed = mobile.normalize(q)
    theta = fixed[:, names.index("base_theta_joint")]
    assert bool(((theta >= -math.pi - 1e-6) & (theta < math.pi + 1e-6)).all())
    # wrapping moves no sphere
    torch.testing.assert_close(mobile.spheres(fixed), mobile.spheres(q), atol=2e-4, rtol=0)
    checker = tp.CollisionChecker(mobile, tp.World())
    assert bool(checker.is_valid(q).all()) and bool(checker.is_valid(fixed).all())
    assert bool(mobile.within_limits(fixed).all())


def test_revolute_values_within_rounding_of_a_limit_are_clamped(mobile):
    names = mobile.joint_names
    k, j = names.index("elbow"), names.index("torso_lift")
    q = torch.zeros(3, mobile.dof, dtype=torch.float64)
    q[:, j] = 0.2
    q[0, k] = 2.2 + 2e-7  # within float32 rounding of the limit
    q[1, k] = -2.2 - 2e-7
    q[2, k] = 2.2 + 1e-3  # really outside: left alone
    out = mobile.normalize(q)
    assert out.dtype == torch.float64
    assert out[0, k].item() == 2.2 and out[1, k].item() == -2.2
    assert out[2, k].item() == pytest.approx(2.2 + 1e-3)
    checker = tp.CollisionChecker(mobile, tp.World())
    valid = checker.is_valid(out.to(torch.float32))
    assert valid.tolist() == [True, True, False]
    # a float32 value one ulp past the float32 limit
    q32 = torch.zeros(1, mobile.dof)
    q32[0, j] = 0.2
    q32[0, k] = float(np.nextafter(np.float32(2.2), np.float32(3)))
    assert not bool(checker.is_valid(q32))
    assert bool(checker.is_valid(mobile.normalize(q32)))


def test_normalize_bad_input(mobile):
    with pytest.raises(InputError, match="normalize"):
        mobile.normalize(torch.zeros(2, 3))
    with pytest.raises(InputError, match="normalize"):
        mobile.normalize(torch.zeros(2, mobile.dof, dtype=torch.int64))
    with pytest.raises(InputError, match="normalize"):
        mobile.normalize(torch.full((1, mobile.dof), float("nan")))


def test_with_frozen(mobile):
    held = mobile.with_frozen({"head_pan": 0.7, "head_tilt": 1.4 + 1e-7, "wheel_left": 9.0})
    assert held is not mobile and held.dof == mobile.dof
    assert held.frozen_joints["head_pan"] == pytest.approx(0.7)
    assert held.frozen_joints["head_tilt"] == 1.4  # clamped onto the limit
    assert held.frozen_joints["wheel_left"] == pytest.approx(9.0 - 2 * math.pi)
    assert held.frozen_joints["wheel_right"] == 0.0
    assert mobile.with_frozen({}) is mobile
    # the head moves with the frozen values; the arm does not
    full = tp.Robot.from_urdf(mobile_urdf(), spheres=MOBILE_SPHERES)
    q = mobile.sample(5, torch.Generator().manual_seed(0))
    q_full = torch.zeros(5, full.dof)
    values = {**dict(zip(mobile.joint_names, q.T)), **held.frozen_joints}
    for i, name in enumerate(full.joint_names):
        q_full[:, i] = values[name]
    torch.testing.assert_close(held.link_transforms(q), full.link_transforms(q_full))
    with pytest.raises(InputError, match="elbow"):
        mobile.with_frozen({"elbow": 0.1})  # a DOF, not a frozen joint
    with pytest.raises(InputError, match="head_tilt"):
        mobile.with_frozen({"head_tilt": 2.0})  # outside its limits
    with pytest.raises(InputError, match="not frozen joints"):
        tp.Robot.from_urdf(
            mobile_urdf(), spheres=MOBILE_SPHERES, end_link="gripper", frozen={"nope": 1.0}
        )


def test_load_mbm_holds_joints_outside_the_group_at_the_start_state(mobile, tmp_path):
    start = {
        "base_x_joint": 0.5,
        "base_y_joint": -0.25,
        "base_theta_joint": math.pi,
        "torso_lift": 0.2,
        "shoulder_pan": 0.3,
        "shoulder_lift": 0.1,
        "elbow": 2.2,
        "wrist_roll": -math.pi,
        "head_pan": 0.6,
        "head_tilt": -0.4,
        "wheel_left": 12.0,
        "wheel_right": -3.0,
    }
    goal = {
        "base_x_joint": 1.0,
        "base_y_joint": 1.0,
        "base_theta_joint": -f32(math.pi),
        "torso_lift": 0.1,
        "shoulder_pan": -0.3,
        "shoulder_lift": 0.2,
        "elbow": -2.2,
        "wrist_roll": f32(math.pi),
    }
    scene, request = tmp_path / "scene0001.yaml", tmp_path / "request0001.yaml"
    scene.write_text(SCENE_YAML)
    request.write_text(mobile_request_yaml(start, goal))
    problem = load_mbm(scene, request, robot=mobile)
    robot = problem.robot
    assert robot.frozen_joints["head_pan"] == pytest.approx(0.6)
    assert robot.frozen_joints["head_tilt"] == pytest.approx(-0.4)
    assert robot.frozen_joints["wheel_left"] == pytest.approx(12.0 - 4 * math.pi)
    assert mobile.frozen_joints["head_pan"] == 0.0  # the robot passed in is unchanged
    checker = tp.CollisionChecker(robot, problem.world)
    ends = torch.stack([problem.start, problem.goal]).to(robot.dtype)
    assert bool(robot.within_limits(ends).all())
    assert checker.is_valid(ends).tolist() == [True, True]
    # the head sits where the start state puts it
    full = tp.Robot.from_urdf(mobile_urdf(), spheres=MOBILE_SPHERES)
    q_full = torch.tensor([[start[n] for n in full.joint_names]])
    head = robot.link_names.index("head")
    torch.testing.assert_close(
        robot.link_transforms(problem.start[None].to(robot.dtype))[0, head],
        full.link_transforms(q_full)[0, head],
        atol=1e-5,
        rtol=0,
    )


def test_load_mbm_clamps_a_frozen_start_value_outside_its_limits(mobile, tmp_path, caplog):
    start = {name: 0.0 for name in mobile.joint_names}
    start.update(torso_lift=0.2, head_tilt=2.5)  # head_tilt's limits are [-0.8, 1.4]
    goal = dict(start)
    del goal["head_tilt"]
    scene, request = tmp_path / "scene0001.yaml", tmp_path / "request0001.yaml"
    scene.write_text(SCENE_YAML)
    request.write_text(mobile_request_yaml(start, goal))
    with caplog.at_level(logging.WARNING, logger="torchplan"):
        problem = load_mbm(scene, request, robot=mobile)
    assert problem.robot.frozen_joints["head_tilt"] == 1.4
    assert any("head_tilt" in r.getMessage() for r in caplog.records)
    with pytest.raises(InputError, match="head_tilt"):
        mobile.with_frozen({"head_tilt": 2.5})
