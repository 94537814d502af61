"""URDF reading: joint types, mimic and frozen joints, limits, mesh paths, primitives, bad files."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
import torch

from torchplan.robot import MeshError, Robot, UnknownLinkError, URDFError
from torchplan.robot._urdf import parse_urdf, resolve_mesh_path


def _pk_reference(robot: Robot, q_full_by_name: dict[str, torch.Tensor]) -> torch.Tensor:
    """pytorch-kinematics FK of the robot's chain, fed every pk joint by name: (B, L, 4, 4)."""
    names = robot.chain.get_joint_parameter_names()
    th = torch.stack([q_full_by_name[n] for n in names], dim=1)
    frames = robot.chain.forward_kinematics(th)
    return torch.stack([frames[name].get_matrix() for name in robot.link_names], dim=1)


def test_toy_joints_and_limits(toy_urdf):
    robot = Robot.from_urdf(toy_urdf, spheres=None)
    assert robot.joint_names == ["lift", "spin", "wrist"]  # the mimic joint is not a DOF
    assert robot.dof == 3
    assert robot.continuous.tolist() == [False, True, False]
    assert torch.allclose(robot.lower, torch.tensor([-0.1, -math.pi, -1.5]))
    assert torch.allclose(robot.upper, torch.tensor([0.3, math.pi, 1.5]))
    assert robot.num_spheres == 0 and robot.spheres(torch.zeros(2, 3)).shape == (2, 0, 4)
    assert len(robot.self_collision_pairs) == 0


def test_toy_fk_with_mimic_against_pytorch_kinematics(toy_urdf):
    robot = Robot.from_urdf(toy_urdf, spheres=None).to(dtype=torch.float64)
    q = robot.sample(40, torch.Generator().manual_seed(0))
    q[:, 1] *= 3.0  # continuous joint: beyond +-pi is fine
    ref = _pk_reference(
        robot,
        {"lift": q[:, 0], "spin": q[:, 1], "wrist": q[:, 2], "wrist_copy": -2 * q[:, 2] + 0.1},
    )
    assert torch.allclose(robot.forward_kinematics(q), ref, atol=1e-6)
    assert torch.allclose(robot.link_transforms(q), ref, atol=1e-6)


def test_end_link_freezes_other_joints(toy_urdf):
    robot = Robot.from_urdf(toy_urdf, spheres=None, end_link="arm")
    assert robot.joint_names == ["lift", "spin"]
    q = torch.tensor([[0.1, 0.4]])
    ref = _pk_reference(
        robot,
        {
            "lift": q[:, 0],
            "spin": q[:, 1],
            "wrist": torch.zeros(1),
            "wrist_copy": torch.full((1,), 0.1),
        },
    )
    assert torch.allclose(robot.link_transforms(q), ref, atol=1e-5)
    with pytest.raises(UnknownLinkError, match="nowhere"):
        Robot.from_urdf(toy_urdf, spheres=None, end_link="nowhere")


def test_urdf_default_axis_is_x(tmp_path):
    path = tmp_path / "axis.urdf"
    path.write_text(
        '<robot name="a"><link name="a"/><link name="b"/>'
        '<joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>'
    )
    robot = Robot.from_urdf(path, spheres=None)
    T = robot.forward_kinematics(torch.tensor([[0.5]]))[0, 1]
    expected = torch.tensor(
        [[1, 0, 0], [0, math.cos(0.5), -math.sin(0.5)], [0, math.sin(0.5), math.cos(0.5)]]
    )
    assert torch.allclose(T[:3, :3], expected, atol=1e-6)
    assert torch.allclose(robot.link_transforms(torch.tensor([[0.5]]))[0, 1], T, atol=1e-6)


def test_package_and_relative_mesh_paths(tmp_path, panda_dir):
    pkg = tmp_path / "my_robot"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "urdf").mkdir()
    shutil.copy(panda_dir / "meshes" / "collision" / "finger.obj", pkg / "meshes" / "finger.obj")
    base = pkg / "urdf"
    found, _ = resolve_mesh_path("package://my_robot/meshes/finger.obj", base, None)
    assert found == pkg / "meshes" / "finger.obj"
    found, _ = resolve_mesh_path("../meshes/finger.obj", base, None)
    assert found.resolve() == (pkg / "meshes" / "finger.obj").resolve()
    found, _ = resolve_mesh_path("package://other/finger.obj", None, {"other": pkg / "meshes"})
    assert found == pkg / "meshes" / "finger.obj"
    missing, tried = resolve_mesh_path("package://nope/x.obj", base, None)
    assert missing is None and any("nope" in t for t in tried)


def _one_link_urdf(tmp_path, geometry: str):
    path = tmp_path / "one.urdf"
    path.write_text(
        '<robot name="one"><link name="body"><collision><geometry>'
        f"{geometry}</geometry></collision></link></robot>"
    )
    return path


def test_bad_urdfs(tmp_path):
    with pytest.raises(URDFError, match="no such file"):
        Robot.from_urdf(tmp_path / "absent.urdf")
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(URDFError, match="does not parse"):
        Robot.from_urdf(broken)
    floating = tmp_path / "floating.urdf"
    floating.write_text(
        '<robot name="f"><link name="a"/><link name="b"/><joint name="j" type="floating">'
        '<parent link="a"/><child link="b"/></joint></robot>'
    )
    with pytest.raises(URDFError, match="floating"):
        Robot.from_urdf(floating)
    nolimit = tmp_path / "nolimit.urdf"
    nolimit.write_text(
        '<robot name="f"><link name="a"/><link name="b"/><joint name="j" type="revolute">'
        '<parent link="a"/><child link="b"/></joint></robot>'
    )
    with pytest.raises(URDFError, match="no <limit>"):
        Robot.from_urdf(nolimit)
    with pytest.raises(ValueError):  # InputError is a ValueError
        Robot.from_urdf(broken)


def test_missing_mesh(tmp_path):
    path = _one_link_urdf(tmp_path, '<mesh filename="package://gone/body.stl"/>')
    with pytest.raises(MeshError, match=r"body\.stl"):
        Robot.from_urdf(path)  # "auto" needs the mesh now
    robot = Robot.from_urdf(path, spheres={"body": [[0.0, 0.0, 0.0, 0.1]]})
    with pytest.raises(MeshError, match="not found"):
        _ = robot.collision_meshes
    unreadable = tmp_path / "bad.obj"
    unreadable.write_text("this is not a mesh")
    path = _one_link_urdf(tmp_path, f'<mesh filename="{unreadable}"/>')
    with pytest.raises(MeshError):
        Robot.from_urdf(path)


def test_primitive_meshes_contain_the_primitive(toy_urdf):
    desc = parse_urdf(toy_urdf)
    robot = Robot.from_urdf(toy_urdf, spheres=None)
    meshes = robot.collision_meshes
    assert set(meshes) == {"base", "slider", "arm", "tip", "follower"}
    # points on the exact cylinder (axis along link x after the rpy) lie inside or on its mesh
    rng = np.random.default_rng(0)
    phi, x = rng.uniform(0, 2 * np.pi, 500), rng.uniform(0.0, 0.3, 500)
    pts = np.stack([x, 0.03 * np.cos(phi), 0.03 * np.sin(phi)], axis=1)
    assert (meshes["arm"].nearest.signed_distance(pts) >= -1e-9).all()
    # the sphere mesh contains the exact sphere (radius 0.04 at (0.02, 0, 0))
    d = rng.normal(size=(500, 3))
    pts = np.array([0.02, 0, 0]) + 0.04 * d / np.linalg.norm(d, axis=1, keepdims=True)
    assert (meshes["tip"].nearest.signed_distance(pts) >= -1e-9).all()
    assert desc.collisions["base"][0].kind == "box"


def test_parser_quieting_is_scoped_and_logged(caplog):
    """The one use of pytorch-kinematics' parser hook: present, restored, logged."""
    import logging

    import pytorch_kinematics.urdf_parser_py.xml_reflection.core as xml_core

    from torchplan.robot._urdf import parse_urdf, quiet_urdf_parser

    before = xml_core.on_error
    with quiet_urdf_parser():
        assert xml_core.on_error is not before
        with caplog.at_level(logging.DEBUG, logger="torchplan"):
            xml_core.on_error("unknown tag")
    assert xml_core.on_error is before
    assert "unknown tag" in caplog.text
    xml = '<robot name="r"><link name="a"><unknown_tag/></link></robot>'
    parse_urdf(xml)
    assert xml_core.on_error is before
