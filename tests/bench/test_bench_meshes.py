"""``torchplan bench prm --sections meshes``: its scenes, helpers and argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from torchplan.bench._mesh_queries import brute_distance, compare_libraries
from torchplan.bench._mesh_scenes import (
    apartment_mesh,
    cover_spheres,
    piano_body_mesh,
    write_piano_cfg,
)
from torchplan.bench.meshes import densify
from torchplan.cli import main as cli


def test_apartment_is_open_sized_and_deterministic():
    a = apartment_mesh(5000, seed=1)
    b = apartment_mesh(5000, seed=1)
    assert not a.is_watertight
    assert 0.8 * 5000 < len(a.faces) < 1.3 * 5000
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_allclose(a.vertices, b.vertices)
    np.testing.assert_allclose(a.bounds, [[-0.2, -0.2, -0.2], [12.2, 6.2, 2.9]], atol=0.2)
    big = apartment_mesh(20000, seed=1)
    assert len(big.faces) > 3 * len(a.faces)
    with pytest.raises(ValueError, match="num_triangles"):
        apartment_mesh(100)


def test_cover_spheres_contain_the_surface():
    body = piano_body_mesh(0)
    spheres = cover_spheres(body, cells=8)
    points, _ = trimesh.sample.sample_surface(body, 3000, seed=0)
    gap = np.linalg.norm(points[:, None] - spheres[None, :, :3], axis=-1) - spheres[None, :, 3]
    assert (gap.min(1) <= 0).all()


def test_brute_distance_matches_trimesh():
    box = trimesh.creation.box(extents=[0.5, 0.3, 0.2])
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, size=(200, 3))
    ref = trimesh.proximity.closest_point(box, pts)[1]
    np.testing.assert_allclose(brute_distance(box.vertices, box.faces, pts), ref, atol=1e-7)


def test_library_comparison_rows():
    rows = compare_libraries(trimesh.creation.icosphere(2), num_points=600)
    names = [r["library"] for r in rows]
    assert any("trimesh" in n for n in names)
    for row in rows:
        assert row["near_pts_per_s"] > 0 and row["uniform_max_err_m"] < 1e-4, row


def test_densify_steps():
    q = torch.tensor([[0.0, 0, 0, 3.1, 0, 0], [0.05, 0.02, 0, -3.1, 0.02, 0.0]])
    dense = densify(q)
    step = (dense[1:] - dense[:-1]).abs()
    step[:, 3] = torch.remainder(step[:, 3] + math.pi, 2 * math.pi) - math.pi
    assert float(step[:, :3].max()) <= 0.01 + 1e-12
    assert float(step[:, 3:].abs().max()) <= 0.01 + 1e-12
    torch.testing.assert_close(dense[-1, :3], q[-1, :3].double())
    assert dense.shape[0] == 10  # yaw crosses +-pi the short way: 0.083 rad, 9 steps


def test_piano_cfg_round_trip(tmp_path):
    """The written problem reads back with the piano's start and goal valid."""
    import torchplan as tp

    cfg, spheres = write_piano_cfg(tmp_path, 4000)
    problem = tp.scenes.load_omplapp(cfg, robot_spheres=spheres, grid_resolution=0.05)
    assert problem.robot.num_spheres == len(spheres)
    ends = torch.stack([problem.start, problem.goal])
    assert bool(problem.is_valid(ends).all())
    torch.testing.assert_close(
        problem.start[3:], torch.tensor([math.pi / 2, 0, 0]), atol=1e-6, rtol=0
    )


def test_meshes_section_arguments(capsys):
    assert cli(["bench", "prm", "--sections", "meshes", "--mesh-sizes", "many"]) == 2
    assert "--mesh-sizes" in capsys.readouterr().err
