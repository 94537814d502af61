"""Point-to-primitive signed distances against trimesh's exact mesh queries and dense samples."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

import torchplan as tp
from torchplan._rotations import quat_xyzw_to_matrix


def _signed_reference(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Exact distance to the mesh surface, negative inside (trimesh: closest point, contains)."""
    _, dist, _ = trimesh.proximity.closest_point(mesh, points)
    return np.where(mesh.contains(points), -dist, dist)


def _pose(quat, pos) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = quat_xyzw_to_matrix(torch.tensor(quat, dtype=torch.float64)).numpy()
    m[:3, 3] = pos
    return m


QUAT = [0.1826, -0.3651, 0.5477, 0.7303]  # not normalised on purpose (World normalises)


def _points(rng, centre, spread, n=3000) -> np.ndarray:
    return np.asarray(centre) + rng.uniform(-spread, spread, size=(n, 3))


def test_quaternion_matches_trimesh():
    q = np.array(QUAT) / np.linalg.norm(QUAT)
    ours = quat_xyzw_to_matrix(torch.tensor(q)).numpy()
    ref = trimesh.transformations.quaternion_matrix([q[3], q[0], q[1], q[2]])[:3, :3]
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_box_distance_matches_exact_mesh_distance():
    rng = np.random.default_rng(0)
    pos, size = [0.3, -0.2, 0.5], [0.4, 0.2, 0.3]
    world = tp.World(cuboids=[[*pos, *QUAT, *size]], dtype=torch.float64)
    mesh = trimesh.creation.box(extents=size, transform=_pose(QUAT, pos))
    pts = _points(rng, pos, 0.35)
    ours = world.distance(torch.tensor(pts)).numpy()
    np.testing.assert_allclose(ours, _signed_reference(mesh, pts), atol=1e-9)
    assert (ours < 0).sum() > 100  # some points inside were tested


def test_cylinder_distance_matches_fine_mesh():
    rng = np.random.default_rng(1)
    pos, height, radius = [-0.1, 0.2, 0.3], 0.5, 0.15
    world = tp.World(cylinders=[[*pos, *QUAT, height, radius]], dtype=torch.float64)
    sections = 128
    mesh = trimesh.creation.cylinder(radius, height, sections=sections, transform=_pose(QUAT, pos))
    pts = _points(rng, pos, 0.35, n=1500)
    ours = world.distance(torch.tensor(pts)).numpy()
    # the polygon is inscribed: off by at most r (1 - cos(pi / sections))
    tol = radius * (1 - np.cos(np.pi / sections)) + 1e-9
    np.testing.assert_allclose(ours, _signed_reference(mesh, pts), atol=tol)
    assert (ours < 0).sum() > 50


def test_capsule_and_sphere_distance_match_dense_segment_samples():
    rng = np.random.default_rng(2)
    a, b, r = np.array([0.1, 0.0, 0.2]), np.array([0.5, 0.3, -0.1]), 0.08
    ball = np.array([-0.3, 0.2, 0.1, 0.12])
    pts = _points(rng, [0.1, 0.1, 0.1], 0.6, n=1500)
    t = np.linspace(0, 1, 4001)[:, None]
    seg = a + t * (b - a)
    ref_caps = np.sqrt(((pts[:, None] - seg[None]) ** 2).sum(-1)).min(1) - r
    ref_ball = np.linalg.norm(pts - ball[:3], axis=1) - ball[3]
    caps = tp.World(capsules=[[*a, *b, r]], dtype=torch.float64)
    balls = tp.World(spheres=[ball], dtype=torch.float64)
    step = np.linalg.norm(b - a) / 4000
    np.testing.assert_allclose(caps.distance(torch.tensor(pts)).numpy(), ref_caps, atol=step)
    np.testing.assert_allclose(balls.distance(torch.tensor(pts)).numpy(), ref_ball, atol=1e-12)


def test_degenerate_capsule_is_a_sphere():
    world = tp.World(capsules=[[0.2, 0.1, 0.0, 0.2, 0.1, 0.0, 0.1]], dtype=torch.float64)
    p = torch.tensor([[0.2, 0.1, 0.5]], dtype=torch.float64)
    assert world.distance(p).item() == pytest.approx(0.4)


def test_world_distance_is_the_min_over_all_obstacles():
    rng = np.random.default_rng(3)
    rows = {
        "cuboids": [
            [0.3, 0.0, 0.0, 0, 0, 0, 1, 0.2, 0.2, 0.2],
            [0.0, 0.4, 0.1, *QUAT, 0.1, 0.3, 0.2],
        ],
        "cylinders": [[-0.3, 0.0, 0.2, *QUAT, 0.3, 0.05]],
        "capsules": [[0.0, -0.3, 0.0, 0.2, -0.4, 0.3, 0.04]],
        "spheres": [[0.0, 0.0, 0.5, 0.1], [0.2, 0.2, -0.3, 0.05]],
    }
    world = tp.World(**rows, dtype=torch.float64)
    pts = torch.tensor(_points(rng, [0, 0, 0], 0.7, n=4000))
    singles = [tp.World(**{k: [row]}, dtype=torch.float64) for k, v in rows.items() for row in v]
    ref = torch.stack([w.distance(pts) for w in singles]).amin(0)
    torch.testing.assert_close(world.distance(pts), ref, rtol=0, atol=1e-12)


def test_distance_keeps_leading_shape_and_empty_world_is_inf():
    world = tp.World(spheres=[[0, 0, 0, 0.1]])
    pts = torch.zeros(2, 5, 7, 3)
    assert world.distance(pts).shape == (2, 5, 7)
    empty = tp.World()
    assert empty.is_empty
    assert torch.isinf(empty.distance(torch.zeros(4, 3))).all()


def test_distance_gradcheck_float64():
    world = tp.World(
        cuboids=[[0.3, 0.0, 0.0, *QUAT, 0.2, 0.3, 0.25]],
        cylinders=[[-0.3, 0.1, 0.2, *QUAT, 0.3, 0.08]],
        capsules=[[0.0, -0.3, 0.0, 0.2, -0.4, 0.3, 0.04]],
        spheres=[[0.0, 0.0, 0.5, 0.1]],
        dtype=torch.float64,
    )
    pts = torch.tensor(
        [
            [0.62, 0.11, 0.07],
            [-0.5, 0.3, 0.4],
            [0.1, -0.5, 0.05],
            [0.05, 0.1, 0.75],
            [0.33, 0.02, 0.01],
        ],
        dtype=torch.float64,
        requires_grad=True,
    )
    assert torch.autograd.gradcheck(world.distance, (pts,))
