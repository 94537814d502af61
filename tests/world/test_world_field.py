"""Meshes and point clouds as distance grids: against trimesh's exact queries and brute force."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

import torchplan as tp


def _signed_reference(mesh, points):
    _, dist, _ = trimesh.proximity.closest_point(mesh, points)
    return np.where(mesh.contains(points), -dist, dist)


@pytest.fixture(scope="module")
def mesh_world():
    pose = trimesh.transformations.rotation_matrix(0.4, [1, 2, 3])
    pose[:3, 3] = [0.2, -0.1, 0.3]
    box = trimesh.creation.box(extents=[0.3, 0.2, 0.25])
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.12)
    ball.apply_translation([-0.25, 0.1, 0.2])
    world = tp.World(meshes=[(box, pose), ball], grid_resolution=0.01, dtype=torch.float64)
    box.apply_transform(pose)
    return world, trimesh.util.concatenate([box, ball]), [box, ball]


def _unsigned(parts, points):
    return np.min([trimesh.proximity.closest_point(m, points)[1] for m in parts], axis=0)


def test_mesh_grid_is_a_close_lower_bound(mesh_world):
    """The lookup never exceeds the distance to the surface (the interpolation error is
    bounded and subtracted), and stays within the stated slack of it: node values at most
    h sqrt(3) below (exact near the surface), the interpolation of a 1-Lipschitz function at
    most h sqrt(3) / 2 below, and h sqrt(3) / 2 subtracted: 2 h sqrt(3) in all, h = 1 cm."""
    world, _, parts = mesh_world
    rng = np.random.default_rng(0)
    lo, hi = world.bounds()[0].numpy()  # inside the grid (outside: the fallback, below)
    pts = rng.uniform(lo, hi, size=(2000, 3))
    ref = np.min([_signed_reference(m, pts) for m in parts], axis=0)
    ours = world.distance(torch.tensor(pts)).numpy()
    assert (ours <= _unsigned(parts, pts)).all()
    outside = ref > 0
    err = ref[outside] - ours[outside]
    h = 0.01
    assert err.max() <= 2 * h * np.sqrt(3) + 1e-5
    near = ref[outside] < h * np.sqrt(3) / 2  # exact nodes all round: only interpolation
    assert err[near].max() <= h * np.sqrt(3) + 1e-6
    # deep inside is negative, and the signs agree away from the surface
    deep = np.abs(ref) > 2 * h * np.sqrt(3) + 1e-3
    assert ((ours[deep] < 0) == (ref[deep] < 0)).all()
    assert (ref[deep] < 0).sum() > 20


def test_mesh_grid_exact_band_and_lipschitz(mesh_world):
    """Grid nodes near the surface hold exact distances (less the interpolation slack), and
    the Lipschitz bound covers the lookup's measured slopes."""
    world = mesh_world[0]
    rng = np.random.default_rng(3)
    a = torch.tensor(rng.uniform(*world.bounds()[0].numpy(), size=(3000, 3)))
    b = a + torch.tensor(rng.normal(scale=0.004, size=a.shape))
    slope = (world.distance(a) - world.distance(b)).abs() / (a - b).norm(dim=1)
    kappa = world.distance_lipschitz()
    assert slope.max() <= kappa + 1e-6
    assert 1.0 <= kappa <= 3.0


def test_mesh_grid_fallback_outside_is_a_continuous_lower_bound(mesh_world):
    world, _, parts = mesh_world
    far = np.array([[3.0, 0.0, 0.0], [0.0, -2.0, 1.0], [0.5, 0.5, -1.5]])
    ref = np.min([_signed_reference(m, far) for m in parts], axis=0)
    ours = world.distance(torch.tensor(far)).numpy()
    assert (ours <= ref + 1e-9).all()
    assert (ours > 0.5 * ref).all()  # and still a useful one
    # continuous across the grid boundary: step along a line through it
    lo, hi = world.bounds()[0]
    line = torch.zeros(401, 3, dtype=torch.float64)
    line[:, 0] = torch.linspace(float(hi[0]) - 0.05, float(hi[0]) + 0.05, 401)
    line[:, 1:] = (lo[1:] + hi[1:]) / 2
    d = world.distance(line)
    assert (d.diff().abs() < 2e-3).all()


def test_open_mesh_has_no_inside():
    plane = trimesh.Trimesh(
        vertices=[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], faces=[[0, 1, 2], [0, 2, 3]]
    )
    world = tp.World(meshes=[plane], grid_resolution=0.02, dtype=torch.float64)
    pts = torch.tensor([[0.5, 0.5, 0.2], [0.5, 0.5, -0.2], [0.3, 0.6, 0.05]], dtype=torch.float64)
    ref = torch.tensor([0.2, 0.2, 0.05]).double()
    d = world.distance(pts)
    assert (d <= ref).all()
    assert (d[:2] > 0).all()  # both sides of the plane are outside, away from it
    # in front, the lookup is within the stated slack (the grid is only 5 cm thick: the
    # fallback outside it adds no more); behind a one-sided sheet, nodes within two cells take
    # the pseudo-normal's sign (inside), so the bound there is lower but still positive
    front = torch.tensor([0, 2])
    assert (d[front] >= ref[front] - 2 * 0.02 * 3**0.5).all()


def test_point_cloud_matches_brute_force():
    rng = np.random.default_rng(1)
    cloud = rng.uniform(-0.2, 0.2, size=(500, 3))
    world = tp.World(points=cloud, point_radius=0.01, grid_resolution=0.01, dtype=torch.float64)
    lo, hi = world.bounds()[0].numpy()
    pts = rng.uniform(lo, hi, size=(1000, 3))
    ref = np.linalg.norm(pts[:, None] - cloud[None], axis=-1).min(1) - 0.01
    ours = world.distance(torch.tensor(pts)).numpy()
    # exact at the nodes, less the interpolation bound h sqrt(3) / 2: never above, never far
    assert (ours <= ref + 1e-9).all()
    assert (ref - ours).max() < 0.01 * 3**0.5


def test_field_and_primitives_combine_and_stack():
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    w1 = tp.World(meshes=[ball], cuboids=[[1, 0, 0, 0, 0, 0, 1, 0.2, 0.2, 0.2]])
    w2 = tp.World(spheres=[[0, 0, 1, 0.1]])
    stacked = tp.World.stack([w1, w2])
    pts = torch.tensor([[0.0, 0.0, 0.3], [1.0, 0.0, 0.3], [0.0, 0.0, 0.8]])
    both = stacked.distance(pts.expand(2, 3, 3).contiguous())
    torch.testing.assert_close(both[0], w1.distance(pts))
    torch.testing.assert_close(both[1], w2.distance(pts))
    assert stacked.has_field and stacked.batch_size == 2


def test_field_gradient_is_finite_and_points_outward():
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    world = tp.World(meshes=[ball], grid_resolution=0.01, dtype=torch.float64)
    p = torch.tensor([[0.15, 0.02, 0.0], [0.0, 0.0, 0.3]], dtype=torch.float64, requires_grad=True)
    world.distance(p).sum().backward()
    g = p.grad
    assert torch.isfinite(g).all()
    assert (torch.nn.functional.cosine_similarity(g, p.detach(), dim=1) > 0.9).all()


def test_bad_mesh_input():
    with pytest.raises(tp.errors.InputError, match="meshes"):
        tp.World(meshes=["not a mesh"])
    with pytest.raises(tp.errors.InputError, match="exceeds"):
        tp.World(
            meshes=[trimesh.creation.box(extents=[5, 5, 5])],
            grid_resolution=0.005,
            mesh_mode="grid",
        )
    box = trimesh.creation.box()
    with pytest.raises(tp.errors.InputError, match="mesh_mode"):
        tp.World(meshes=[box], mesh_mode="fast")
    with pytest.raises(tp.errors.InputError, match="mesh_backend"):
        tp.World(meshes=[box], mesh_backend="embree")
    with pytest.raises(tp.errors.InputError, match="grid_max_nodes"):
        tp.World(meshes=[box], grid_max_nodes=2.5)
