"""Mesh worlds: exact mode, backends, open meshes, chunked grids, and FCL as the oracle."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

import torchplan as tp
from torchplan.world._mesh import MeshQuery, winding_number

needs_warp = pytest.mark.skipif(not tp.world.warp_available(), reason="needs warp-lang")


def _open_box(extents=(0.4, 0.3, 0.2), hole: int = 0):
    """A box with its first ``hole`` + 2 faces (one side) missing: not watertight."""
    box = trimesh.creation.box(extents=extents)
    keep = np.ones(len(box.faces), bool)
    keep[: 2 + hole] = False
    return trimesh.Trimesh(box.vertices, box.faces[keep], process=False)


def _reference(meshes, points, winding: bool = False):
    """Distance to the surface and inside (winding number > 1/2), or the winding number."""
    dist = np.min([trimesh.proximity.closest_point(m, points)[1] for m in meshes], axis=0)
    w = np.zeros(len(points))
    for m in meshes:
        v, f = torch.as_tensor(m.vertices), torch.as_tensor(m.faces)
        w += winding_number(v, f, torch.as_tensor(points)).numpy()
    return dist, (w if winding else w > 0.5)


def test_winding_number_of_closed_and_open_meshes():
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    v, f = torch.as_tensor(ball.vertices), torch.as_tensor(ball.faces)
    w = winding_number(v, f, torch.tensor([[0.0, 0, 0], [0.2, 0.1, 0], [2.0, 0, 0]]).double())
    torch.testing.assert_close(w, torch.tensor([1.0, 1.0, 0.0]).double(), atol=1e-9, rtol=0)
    box = _open_box()
    v, f = torch.as_tensor(box.vertices), torch.as_tensor(box.faces)
    w = winding_number(v, f, torch.zeros(1, 3).double())
    assert 0.5 < float(w) < 1.0  # one face of six missing: wrapped most of the way


@needs_warp
def test_backends_agree_with_brute_force():
    box = _open_box(hole=2)
    rng = np.random.default_rng(0)
    pts = torch.as_tensor(rng.uniform(-0.4, 0.4, size=(400, 3)))
    dist, inside = _reference([box], pts.numpy())
    for backend in ("warp", "trimesh"):
        q = MeshQuery([box], backend)
        d, _ = q.closest(pts, max_dist=10.0)
        np.testing.assert_allclose(d.double().numpy(), dist, atol=1e-5)
        assert (q.inside(pts).cpu().numpy() == inside).mean() > 0.99


@needs_warp
def test_exact_mode_matches_the_reference_and_is_differentiable():
    meshes = [_open_box(), trimesh.creation.icosphere(subdivisions=2, radius=0.1)]
    meshes[1].apply_translation([0.5, 0, 0])
    world = tp.World(meshes=meshes, mesh_mode="exact", dtype=torch.float64)
    assert world.mesh_mode == "exact" and not world.has_field and not world.is_empty
    rng = np.random.default_rng(1)
    pts = rng.uniform([-0.4, -0.3, -0.3], [0.8, 0.3, 0.3], size=(600, 3))
    dist, inside = _reference(meshes, pts)
    p = torch.tensor(pts, requires_grad=True)
    d = world.distance(p)
    ref = np.where(inside, -dist, dist)
    np.testing.assert_allclose(d.detach().numpy(), ref, atol=1e-4)
    assert (np.abs(d.detach().numpy()) <= dist + 1e-9).all()  # never above the surface distance
    d.sum().backward()
    assert torch.isfinite(p.grad).all()
    far = np.abs(ref) > 1e-3
    np.testing.assert_allclose(p.grad.norm(dim=1).numpy()[far], 1.0, atol=1e-6)
    assert world.distance_lipschitz() == 1.0
    # bounds cover the meshes (the checker's broad phase relies on them)
    lo, hi = world.bounds()[0]
    assert (lo.numpy() <= meshes[0].bounds[0] + 1e-9).all()
    assert (hi.numpy() >= meshes[1].bounds[1] - 1e-9).all()


@needs_warp
def test_exact_and_grid_worlds_stack_and_move():
    box = _open_box()
    exact = tp.World(meshes=[box], mesh_mode="exact")
    grid = tp.World(meshes=[box], mesh_mode="grid", grid_resolution=0.02)
    plain = tp.World(spheres=[[0, 0, 1, 0.1]])
    stacked = tp.World.stack([exact, grid, plain])
    assert stacked.mesh_mode == "mixed"
    pts = torch.rand(3, 40, 3) - 0.5
    d = stacked.distance(pts)
    torch.testing.assert_close(d[0], exact.distance(pts[0]))
    torch.testing.assert_close(d[1], grid.distance(pts[1]))
    torch.testing.assert_close(d[2], plain.distance(pts[2]))
    moved = exact.to(dtype=torch.float64)
    torch.testing.assert_close(
        moved.distance(pts[0].double()), exact.distance(pts[0]).double(), atol=1e-6, rtol=0
    )


def test_auto_mode_and_missing_library(monkeypatch):
    box = _open_box()
    world = tp.World(meshes=[box], grid_resolution=0.02)
    assert world.mesh_mode == "grid"
    monkeypatch.setattr("torchplan.world._world.warp_available", lambda: False)
    with pytest.raises(ImportError, match=r"torchplan\[mesh\]"):
        tp.World(meshes=[box], mesh_mode="exact")
    with pytest.raises(tp.errors.InputError, match="grid_max_nodes"):
        tp.World(meshes=[box], grid_resolution=0.01, grid_max_nodes=1000)
    # without the library the grid still builds, by trimesh
    assert tp.World(meshes=[box], mesh_backend="trimesh", grid_resolution=0.04).has_field


@needs_warp
def test_auto_mode_goes_exact_when_the_grid_does_not_fit():
    world = tp.World(meshes=[_open_box()], grid_resolution=0.005, grid_max_nodes=10_000)
    assert world.mesh_mode == "exact"


def test_grid_of_an_open_scene_by_both_backends_is_conservative():
    """An open scene (no floor face, a hole in a wall): both backends give lower bounds of the
    surface distance, and the trimesh backend needs no optional library."""
    parts = [_open_box((1.0, 0.8, 0.5), hole=4), trimesh.creation.icosphere(1, radius=0.1)]
    parts[1].apply_translation([0.2, 0.1, -0.1])
    rng = np.random.default_rng(2)
    pts = rng.uniform([-0.6, -0.5, -0.3], [0.6, 0.5, 0.3], size=(1500, 3))
    dist, w = _reference(parts, pts, winding=True)
    # clearly outside (the slope-1 envelope lowers values near the hole, where the inside
    # and outside meet away from the surface: conservative, and not tight there)
    outside = w < 0.02
    backends = ["trimesh"] + (["warp"] if tp.world.warp_available() else [])
    for backend in backends:
        world = tp.World(meshes=parts, grid_resolution=0.03, mesh_backend=backend)
        d = world.distance(torch.tensor(pts, dtype=torch.float32)).numpy()
        assert (d <= dist + 1e-6).all(), backend
        assert (dist - d)[outside].max() <= 2 * 0.03 * 3**0.5 + 1e-5, backend
        assert (d[w > 0.9] < 0).all(), backend


@needs_warp
def test_checker_on_an_open_mesh_scene_never_misses_an_fcl_collision():
    """The piano's spheres in a small open-mesh room, against FCL's mesh-mesh test: no
    configuration called free collides (grid and exact worlds)."""
    pytest.importorskip("fcl")
    from torchplan.bench._mesh_scenes import piano_body_mesh
    from torchplan.collision.oracle import MeshOracle
    from torchplan.scenes._bodies import body_spheres
    from torchplan.scenes._rigid import piano_parts

    parts = []
    for extents, centre in (
        ((4.0, 3.0, 0.1), (0.0, 0.0, -1.05)),  # floor
        ((0.1, 3.0, 2.0), (-2.05, 0.0, 0.0)),  # walls
        ((4.0, 0.1, 2.0), (0.0, 1.55, 0.0)),
        ((1.0, 0.6, 0.7), (-1.0, -0.6, -0.65)),  # a table
    ):
        part = _open_box(extents, hole=len(parts) % 3)
        part.apply_translation(centre)
        parts.append(part)
    pillar = trimesh.creation.cylinder(radius=0.3, height=2.0)
    pillar.apply_translation([0.8, 0.4, 0.0])
    scene = trimesh.util.concatenate([*parts, pillar])
    robot = tp.Robot.free_flyer(body_spheres(piano_parts()), [[-1.8, -1.3, -0.8], [1.8, 1.3, 0.8]])
    oracle = MeshOracle(robot, {"body": piano_body_mesh(0)})
    oracle.set_world(meshes=[scene])
    gen = torch.Generator().manual_seed(0)
    q = robot.lower + (robot.upper - robot.lower) * torch.rand(400, 6, generator=gen)
    hit, _ = oracle.check(q, self_collision=False)
    assert 50 < hit.sum() < 350
    for mode in ("grid", "exact"):
        world = tp.World(meshes=[scene], mesh_mode=mode, grid_resolution=0.03)
        free = tp.CollisionChecker(robot, world).is_valid(q).numpy()
        assert not (free & hit).any(), mode
        # and not everything called colliding (the spheres reach up to 15 cm beyond the body)
        assert free.sum() > 0.3 * (~hit).sum(), mode
