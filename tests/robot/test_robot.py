"""Robot: FK against pytorch-kinematics, sphere posing against a naive per-link reference,
sphere sources, devices and dtypes, bad input."""

from __future__ import annotations

import pytest
import torch

from torchplan.errors import DeviceError, DTypeError, NonFiniteError, ShapeError
from torchplan.robot import Robot


def _naive_spheres(robot: Robot, q: torch.Tensor) -> torch.Tensor:
    """Reference: pytorch-kinematics link poses, then each sphere by its own link's 4x4."""
    T = robot.forward_kinematics(q)  # (B, L, 4, 4)
    out = []
    for s in range(robot.num_spheres):
        T_link = T[:, int(robot.sphere_links[s])]
        c = robot.spheres_local[s]
        centre = T_link[:, :3, :3] @ c[:3] + T_link[:, :3, 3]
        out.append(torch.cat([centre, c[3].expand(len(q), 1)], dim=1))
    return torch.stack(out, dim=1)


def test_panda_model(panda_published):
    robot = panda_published
    assert robot.dof == 7
    assert robot.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    assert robot.num_spheres == 59
    assert not robot.continuous.any()
    assert robot.lower.shape == robot.upper.shape == (7,)
    assert (robot.lower < robot.upper).all()
    assert robot.link_names[0] == "panda_link0"
    assert not robot.is_free_flyer


def test_fk_matches_pytorch_kinematics(panda_published):
    import pytorch_kinematics as pk

    robot = panda_published
    q = robot.sample(64, torch.Generator().manual_seed(1))
    chain = pk.build_chain_from_urdf(open(robot._desc.source, "rb").read())
    frames = chain.forward_kinematics(q)  # dict name -> Transform3d
    T = robot.forward_kinematics(q)
    T_fast = robot.link_transforms(q)
    for k, name in enumerate(robot.link_names):
        ref = frames[name].get_matrix()
        assert torch.allclose(T[:, k], ref, atol=1e-5), name
        assert torch.allclose(T_fast[:, k], ref, atol=1e-5), name


def test_spheres_match_naive_reference(panda_published):
    robot = panda_published
    q = robot.sample(50, torch.Generator().manual_seed(2))
    got = robot.spheres(q)
    assert got.shape == (50, 59, 4)
    assert torch.allclose(got, _naive_spheres(robot, q), atol=1e-5)


def test_bad_configurations(panda_published):
    robot = panda_published
    with pytest.raises(ShapeError, match=r"\(B, 7\)"):
        robot.spheres(torch.zeros(3, 6))
    with pytest.raises(ShapeError):
        robot.spheres(torch.zeros(7))
    with pytest.raises(DTypeError, match="float32"):
        robot.spheres(torch.zeros(3, 7, dtype=torch.float64))
    with pytest.raises(DTypeError):
        robot.spheres(torch.zeros(3, 7, dtype=torch.int64))
    with pytest.raises(NonFiniteError):
        robot.spheres(torch.full((3, 7), float("nan")))
    with pytest.raises(ShapeError):
        robot.forward_kinematics(torch.zeros(3, 8))
    # out of limits is not an error
    far = robot.upper.expand(4, 7) + 1.0
    assert robot.spheres(far).shape == (4, 59, 4)
    assert not robot.within_limits(far).any()


def test_wrong_device(panda_published):
    robot = panda_published.to(device="meta")
    with pytest.raises(DeviceError, match="meta"):
        robot.spheres(torch.zeros(2, 7))
