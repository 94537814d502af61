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


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_device_and_dtype(panda_published, device, dtype):
    robot = panda_published.to(device=device, dtype=dtype)
    assert robot.lower.device.type == device.type and robot.lower.dtype == dtype
    assert panda_published.dtype == torch.float32  # .to returns a copy
    q = robot.sample(16)
    assert q.device.type == device.type and q.dtype == dtype
    s = robot.spheres(q)
    assert s.device.type == device.type and s.dtype == dtype
    T = robot.forward_kinematics(q)
    assert T.shape == (16, len(robot.link_names), 4, 4) and T.dtype == dtype
    assert torch.allclose(robot.link_transforms(q), T, atol=1e-5)
    ref = panda_published.to(dtype=torch.float64).spheres(q.double().cpu())
    assert torch.allclose(s.double().cpu(), ref, atol=1e-5)
    out = torch.empty_like(s)
    assert robot.spheres(q, out=out) is out and torch.equal(out, s)
    assert robot.self_collision_pairs.device.type == device.type


def test_spheres_gradcheck(panda_published):
    robot = panda_published.to(dtype=torch.float64)
    q = robot.sample(3, torch.Generator().manual_seed(4)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: robot.spheres(x)[..., :3], (q,))
    assert torch.autograd.gradcheck(lambda x: robot.link_transforms(x), (q,))


def test_within_limits_and_continuous(toy_urdf):
    robot = Robot.from_urdf(toy_urdf, spheres=None)
    q = torch.tensor([[0.0, 10.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, -1.6]])
    assert robot.within_limits(q).tolist() == [True, False, False]


def test_sphere_posing_is_deterministic_and_batch_independent(panda_published):
    q = panda_published.sample(10, torch.Generator().manual_seed(8))
    full = panda_published.spheres(q)
    assert torch.equal(full, panda_published.spheres(q))
    assert torch.allclose(full[3:4], panda_published.spheres(q[3:4]), atol=1e-6)
    assert panda_published.spheres(q[:0]).shape == (0, 59, 4)


def test_chunked_posing_matches_the_autograd_path(panda_published):
    """Large no-grad batches are posed in row blocks; they must equal the one-shot path."""
    robot = panda_published
    q = robot.sample(robot._kin.chunk * 2 + 123, torch.Generator().manual_seed(9))
    blocked = robot.spheres(q)
    whole = robot.spheres(q.clone().requires_grad_(True)).detach()
    assert torch.allclose(blocked, whole, atol=1e-6)
    rows = torch.tensor([0, robot._kin.chunk, len(q) - 1])
    assert torch.allclose(blocked[rows], _naive_spheres(robot, q[rows]), atol=1e-5)
