"""Configuration spaces and counter-based sampling: properties, oracles, bad input, devices."""

from __future__ import annotations

import math

import pytest
import torch
from scipy import stats

from torchplan._rotations import (
    euler_to_matrix,
    euler_to_quaternion,
    matrix_to_euler,
    quat_wxyz_to_matrix,
)
from torchplan.errors import InputError
from torchplan.planners import BoxSpace, ConfigSpace, SE3Space, hash_uniform, space_from_robot


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64)


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=torch.float64)


# --- counter-based sampling -----------------------------------------------------------------


def test_hash_uniform_is_a_pure_function_of_the_counter(device):
    idx = torch.arange(1000, device=device)
    u = hash_uniform(7, idx, 5)
    assert u.shape == (1000, 5) and u.dtype == torch.float32 and u.device == device
    assert bool((u >= 0).all()) and bool((u < 1).all())
    # any split of the batch, any order, gives the same numbers
    parts = torch.cat([hash_uniform(7, idx[:333], 5), hash_uniform(7, idx[333:], 5)])
    assert torch.equal(parts, u)
    perm = torch.randperm(1000, generator=torch.Generator().manual_seed(0)).to(device)
    assert torch.equal(hash_uniform(7, idx[perm], 5), u[perm])
    assert not torch.equal(hash_uniform(8, idx, 5), u)
    assert not torch.equal(hash_uniform(7, idx, 5, stream=1), u)
    # the same on every device
    assert torch.equal(hash_uniform(7, idx.cpu(), 5), u.cpu())


def test_hash_uniform_is_uniform_and_uncorrelated():
    u = hash_uniform(0, torch.arange(200_000), 4, dtype=torch.float64)
    for d in range(4):
        assert stats.kstest(u[:, d].numpy(), "uniform").pvalue > 1e-4
    corr = torch.corrcoef(u.T) - torch.eye(4, dtype=torch.float64)
    assert float(corr.abs().max()) < 0.01
    # consecutive counters are independent too
    lag = torch.corrcoef(torch.stack([u[:-1, 0], u[1:, 0]]))[0, 1]
    assert abs(float(lag)) < 0.01
    # 2-D cells are filled evenly (chi-square over 16 x 16 cells)
    cells = (u[:, :2] * 16).long()
    counts = torch.bincount(cells[:, 0] * 16 + cells[:, 1], minlength=256).double()
    assert stats.chisquare(counts.numpy()).pvalue > 1e-4


def test_sampling_does_not_depend_on_the_batch_split():
    space = SE3Space([0, 0, 0], [1, 2, 3], rotation_weight=0.5)
    idx = torch.arange(500)
    whole = space.sample(idx, seed=3)
    split = torch.cat([space.sample(idx[:17], seed=3), space.sample(idx[17:], seed=3)])
    # the random numbers are bit-identical; sin/cos/atan2 of them may differ in the last bit
    # between the vectorised and the scalar code paths of a CPU kernel
    assert torch.allclose(whole, split, rtol=0, atol=1e-6)
    box = BoxSpace([-1, -2], [1, 2], continuous=[False, True])
    assert torch.equal(box.sample(idx, 1)[100:], box.sample(idx[100:], 1))


# --- BoxSpace -------------------------------------------------------------------------------


def test_box_space_weighted_metric_and_bounds(device):
    space = BoxSpace(
        torch.tensor([-1.0, 0.0, -3.0], device=device),
        torch.tensor([1.0, 2.0, 3.0], device=device),
        weights=[2.0, 1.0, 0.5],
    )
    a = torch.tensor([[0.0, 0.0, 0.0]], device=device)
    b = torch.tensor([[1.0, 2.0, 2.0]], device=device)
    assert torch.allclose(space.distance(a, b), torch.tensor([math.sqrt(4 + 4 + 1)], device=device))
    s = space.sample(torch.arange(2000, device=device))
    assert bool(space.contains(s).all())
    assert s.device == device
    assert not bool(space.contains(torch.tensor([[1.5, 1.0, 0.0]], device=device)).any())
    mid = space.interpolate(a, b, torch.tensor([0.5], device=device))
    assert torch.allclose(mid, (a + b) / 2)
    # the embedding's plain l2 distance is the weighted metric
    e = space.embed(torch.cat([a, b]))
    assert torch.allclose((e[0] - e[1]).norm(), space.distance(a, b)[0])
    assert space.extent == pytest.approx(math.sqrt(16 + 4 + 9))
    assert space.resolution == pytest.approx(0.01 * space.extent)


def test_box_space_continuous_joints_wrap():
    space = BoxSpace([-1.0, 0.0], [1.0, 0.0 + 1.0], continuous=[False, True])
    a = torch.tensor([0.0, 3.0])
    b = torch.tensor([0.0, -3.0])
    assert float(space.distance(a, b)) == pytest.approx(2 * math.pi - 6.0, abs=1e-5)
    # the interpolation goes the short way round, through ±π, and stays canonical
    path = space.interpolate(a.expand(11, 2), b.expand(11, 2), torch.linspace(0, 1, 11))
    assert bool((path[:, 1].abs() >= 3.0 - 1e-5).all())
    assert bool((path[:, 1] >= -math.pi).all()) and bool((path[:, 1] < math.pi).all())
    steps = space.distance(path[:-1], path[1:])
    assert torch.allclose(steps, torch.full_like(steps, (2 * math.pi - 6.0) / 10), atol=1e-5)
    # any angle is inside; the bounded joint still has bounds
    assert bool(space.contains(torch.tensor([[0.5, 10.0]])).all())
    assert not bool(space.contains(torch.tensor([[1.5, 0.0]])).any())
    # embedding: (cos, sin) chord approximates the arc
    e = space.embed(torch.stack([a, b]))
    assert e.shape == (2, 3)
    chord = float((e[0] - e[1]).norm())
    arc = float(space.distance(a, b))
    assert chord <= arc + 1e-6 and chord > 0.99 * arc
    assert torch.allclose(
        space.normalize(torch.tensor([0.0, 7.0])), torch.tensor([0.0, 7.0 - 2 * math.pi])
    )


def test_box_space_delta_is_the_geodesic_step():
    space = BoxSpace([-1.0, 0.0], [1.0, 1.0], continuous=[False, True])
    a = torch.tensor([[0.5, 3.0], [-0.5, -1.0]])
    b = torch.tensor([[-0.25, -3.0], [0.75, 1.5]])
    d = space.delta(a, b)
    assert torch.allclose(d[:, 0], b[:, 0] - a[:, 0])
    # the continuous joint steps the short way round: 3 -> -3 is +(2π - 6), not -6
    assert torch.allclose(d[:, 1], torch.tensor([2 * math.pi - 6.0, 2.5]), atol=1e-6)
    t = torch.tensor([0.3, 0.7])
    assert torch.allclose(space.interpolate(a, b, t), space.normalize(a + t[:, None] * d))
    assert torch.allclose(space.distance(a, b), (d * space.weights).norm(dim=-1))


def test_box_space_bad_input():
    with pytest.raises(InputError, match="upper > lower"):
        BoxSpace([0.0, 1.0], [1.0, 1.0])
    with pytest.raises(InputError, match="weights"):
        BoxSpace([0.0], [1.0], weights=[-1.0])
    with pytest.raises(InputError, match=r"shape \(2,\)"):
        BoxSpace([0.0, 0.0], [1.0, 1.0, 1.0])
    with pytest.raises(InputError, match="resolution"):
        BoxSpace([0.0], [1.0], resolution=0.0)
    with pytest.raises(InputError):
        BoxSpace([0.0, float("nan")], [1.0, 1.0])


# --- rotations and SE(3) --------------------------------------------------------------------


def test_euler_chart_matches_the_free_flyer_convention():
    g = torch.Generator().manual_seed(0)
    e = (torch.rand(50, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor(
        [2 * math.pi, math.pi, 2 * math.pi], dtype=torch.float64
    )
    m = euler_to_matrix(e)
    for i in range(5):
        y, p, r = e[i].tolist()
        assert torch.allclose(m[i], _rz(y) @ _ry(p) @ _rx(r), atol=1e-12)
    # round trip through the chart, gimbal lock included: the rotation is reproduced
    locked = e.clone()
    locked[:10, 1] = math.pi / 2
    locked[10:20, 1] = -math.pi / 2
    for batch in (e, locked):
        back = matrix_to_euler(euler_to_matrix(batch))
        assert torch.allclose(euler_to_matrix(back), euler_to_matrix(batch), atol=1e-9)
        assert bool((back[:, 1].abs() <= math.pi / 2 + 1e-12).all())
    q = euler_to_quaternion(e)
    assert torch.allclose(q.norm(dim=-1), torch.ones(50, dtype=torch.float64))
    assert torch.allclose(quat_wxyz_to_matrix(-q), m)  # q and -q are one rotation


def _angle_oracle(ea, eb):
    """Rotation angle between Euler triples from the trace of Ra^T Rb (float64)."""
    ra, rb = euler_to_matrix(ea.double()), euler_to_matrix(eb.double())
    tr = (ra.transpose(-1, -2) @ rb).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.arccos(((tr - 1) / 2).clamp(-1, 1))


def test_se3_metric_properties(device):
    space = SE3Space(
        torch.zeros(3, device=device),
        torch.tensor([4.0, 3.0, 2.0], device=device),
        rotation_weight=0.7,
    )
    a, b, c = (space.sample(torch.arange(i * 400, (i + 1) * 400, device=device)) for i in range(3))
    dab = space.distance(a, b)
    assert torch.allclose(dab, space.distance(b, a), atol=1e-5)
    assert torch.allclose(space.distance(a, a), torch.zeros(400, device=device), atol=2e-3)
    assert bool((space.distance(a, c) <= dab + space.distance(b, c) + 1e-4).all())
    # rotation part against the trace formula
    theta = _angle_oracle(a[:, 3:].cpu(), b[:, 3:].cpu())
    expect = torch.sqrt(((a[:, :3] - b[:, :3]).cpu().double() ** 2).sum(-1) + (0.7 * theta) ** 2)
    assert torch.allclose(dab.cpu().double(), expect, atol=1e-4)
    # two Euler triples of one rotation are at distance 0
    y, p, r = a[:, 3], a[:, 4], a[:, 5]
    twin = torch.stack([y + math.pi, math.pi - p, r + math.pi], -1)
    twin = torch.cat([a[:, :3], space.normalize(torch.cat([a[:, :3], twin], -1))[:, 3:]], -1)
    assert torch.allclose(space.distance(a, twin), torch.zeros(400, device=device), atol=2e-3)


def test_se3_interpolation_is_the_geodesic():
    space = SE3Space([0, 0, 0], [4, 3, 2], rotation_weight=0.7)
    dtype = torch.float64
    space = space.to(dtype=dtype)
    a = space.sample(torch.arange(300))
    b = space.sample(torch.arange(300, 600))
    d = space.distance(a, b)
    assert torch.allclose(
        space.interpolate(a, b, torch.zeros(300, dtype=dtype)), a, atol=1e-9
    ) or bool(
        (space.distance(space.interpolate(a, b, torch.zeros(300, dtype=dtype)), a) < 1e-7).all()
    )
    assert bool(
        (space.distance(space.interpolate(a, b, torch.ones(300, dtype=dtype)), b) < 1e-7).all()
    )
    for s, t in ((0.0, 0.3), (0.25, 0.75), (0.4, 1.0)):
        qs = space.interpolate(a, b, torch.full((300,), s, dtype=dtype))
        qt = space.interpolate(a, b, torch.full((300,), t, dtype=dtype))
        assert torch.allclose(space.distance(qs, qt), (t - s) * d, atol=1e-7)
    mid = space.interpolate(a, b, torch.full((300,), 0.5, dtype=dtype))
    assert bool(space.contains(mid).all())
    # a short rotation stays short: no Euler-chart detour
    near = a.clone()
    near[:, 3] = near[:, 3] + 0.01
    path = torch.stack(
        [space.interpolate(a, near, torch.full((300,), t, dtype=dtype)) for t in (0.5,)]
    )
    assert bool((space.distance(path[0], a) <= space.distance(a, near) + 1e-9).all())


def test_se3_uniform_rotations_and_embedding():
    space = SE3Space([0, 0, 0], [1, 1, 1], rotation_weight=1.0)
    q = space.sample(torch.arange(100_000)).double()
    rot = euler_to_matrix(q[:, 3:])
    # Haar measure: E[R] = 0, and the angle from the identity has density (1 - cos θ) / π
    assert float(rot.mean(0).abs().max()) < 0.01
    theta = _angle_oracle(torch.zeros_like(q[:2000, 3:]), q[:2000, 3:]).numpy()
    cdf = lambda t: (t - torch.sin(torch.as_tensor(t)).numpy()) / math.pi  # noqa: E731
    assert stats.kstest(theta, cdf).pvalue > 1e-3
    # the embedding's chord is monotone in the metric and tight for near configurations
    a, b = space.sample(torch.arange(2000)), space.sample(torch.arange(2000, 4000))
    chord = (space.embed(a) - space.embed(b)).norm(dim=-1)
    metric = space.distance(a, b)
    assert bool((chord <= metric + 1e-4).all())
    close = space.interpolate(a, b, torch.full((2000,), 0.02))
    ratio = (space.embed(a) - space.embed(close)).norm(dim=-1) / space.distance(a, close)
    assert float(ratio.min()) > 0.98


def test_space_state_dict_round_trip_and_to():
    for space in (
        BoxSpace([-1, -2], [1, 2], continuous=[True, False], weights=[2, 3], resolution=0.1),
        SE3Space([0, 0, 0], [1, 2, 3], rotation_weight=0.4, resolution=0.02),
    ):
        back = ConfigSpace.from_state_dict(space.state_dict())
        x = space.sample(torch.arange(64))
        assert torch.equal(back.sample(torch.arange(64)), x)
        assert torch.equal(back.distance(x[:32], x[32:]), space.distance(x[:32], x[32:]))
        assert back.resolution == space.resolution
        assert space.to(dtype=torch.float64).sample(torch.arange(4)).dtype == torch.float64


def test_se3_bad_input():
    with pytest.raises(InputError, match="upper > lower"):
        SE3Space([0, 0, 0], [1, 0, 1])
    with pytest.raises(InputError, match="rotation_weight"):
        SE3Space([0, 0, 0], [1, 1, 1], rotation_weight=0.0)
    with pytest.raises(InputError):
        SE3Space([0, 0], [1, 1])


# --- spaces from robots ---------------------------------------------------------------------


class _TwoLinkArm:
    """A planar 2-link arm (links 1.0 and 0.5) with a sphere of radius 0.05 at each link end."""

    dof = 2
    is_free_flyer = False
    lower = torch.tensor([-math.pi, -2.0])
    upper = torch.tensor([math.pi, 2.0])
    continuous = torch.tensor([True, False])

    def spheres(self, q):
        a, b = q[:, 0], q[:, 0] + q[:, 1]
        p1 = torch.stack([torch.cos(a), torch.sin(a), torch.zeros_like(a)], -1)
        p2 = p1 + 0.5 * torch.stack([torch.cos(b), torch.sin(b), torch.zeros_like(b)], -1)
        c = torch.stack([p1, p2], 1)
        return torch.cat([c, torch.full((q.shape[0], 2, 1), 0.05)], -1)


class _Flyer:
    dof = 6
    is_free_flyer = True
    lower = torch.tensor([0.0, 0.0, 0.0, -math.pi, -math.pi / 2, -math.pi])
    upper = torch.tensor([2.0, 2.0, 2.0, math.pi, math.pi / 2, math.pi])
    continuous = torch.tensor([False, False, False, True, False, True])

    def spheres(self, q):
        body = torch.tensor([[0.3, 0.0, 0.0, 0.1], [-0.3, 0.0, 0.0, 0.1]])
        rot = euler_to_matrix(q[:, 3:])
        c = q[:, None, :3] + (rot @ body[:, :3].T).transpose(1, 2)
        return torch.cat([c, body[None, :, 3:].expand(q.shape[0], -1, -1)], -1)


def test_space_from_robot_weights_are_sphere_speeds():
    space = space_from_robot(_TwoLinkArm())
    assert isinstance(space, BoxSpace)
    # joint 1 moves the far sphere at up to 1.5 m/rad, joint 2 at 0.5 m/rad
    assert space.weights[0].item() == pytest.approx(1.5, rel=0.02)
    assert space.weights[1].item() == pytest.approx(0.5, rel=0.02)
    assert bool(space.continuous[0]) and not bool(space.continuous[1])
    assert space.resolution == pytest.approx(0.05)
    flyer = space_from_robot(_Flyer())
    assert isinstance(flyer, SE3Space)
    assert flyer.rotation_weight == pytest.approx(0.4, rel=1e-5)
    assert flyer.resolution == pytest.approx(0.1)
    assert space_from_robot(_Flyer(), resolution=0.5).resolution == 0.5
