"""The conservative sphere fitter: coverage (sampled densely and certified), tightness, the
certificate itself, the inside test, the cache."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from torchplan.errors import InputError
from torchplan.robot._fit import (
    SphereFitConfig,
    certified_protrusion,
    evaluate_spheres,
    fit_spheres,
    surface_subdivision,
    winding_number,
)


def _dense_gap(mesh: trimesh.Trimesh, spheres: np.ndarray, n: int = 20_000) -> float:
    """Largest distance outside the union over random surface points and every vertex
    (independent of the fitter's own samples)."""
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=1)
    pts = np.concatenate([pts, mesh.vertices])
    d = np.linalg.norm(pts[:, None] - spheres[None, :, :3], axis=-1) - spheres[None, :, 3]
    return float(d.min(1).max())


@pytest.mark.parametrize(
    "mesh",
    [
        trimesh.creation.box(extents=(0.3, 0.1, 0.05)),
        trimesh.creation.cylinder(radius=0.04, height=0.25, sections=32),
        trimesh.creation.annulus(r_min=0.03, r_max=0.06, height=0.02, sections=32),
    ],
    ids=["box", "cylinder", "annulus"],
)
def test_fit_is_conservative(mesh):
    config = SphereFitConfig(tolerance=0.001, cache=False)
    fit = fit_spheres(mesh, config)
    K = len(fit.spheres)
    assert fit.report.num_spheres == K >= 1
    assert (fit.spheres[:, 3] > 0).all()
    # certified over the whole surface, and checked again on independent dense samples
    assert fit.report.protrusion_bound <= config.tolerance + 1e-9
    assert _dense_gap(mesh, fit.spheres) <= config.tolerance + 1e-9
    # tight: no sphere reaches much further than offset outside the mesh's bounding box
    lo, hi = mesh.bounds
    reach = np.maximum(lo - (fit.spheres[:, :3] - fit.spheres[:, 3:]), 0).max()
    reach = max(reach, np.maximum((fit.spheres[:, :3] + fit.spheres[:, 3:]) - hi, 0).max())
    assert reach <= fit.report.offset + 0.01
    assert fit.report.uncovered_volume <= 0.01 * fit.report.mesh_volume


def test_tighter_offset_gives_more_spheres_and_less_excess():
    mesh = trimesh.creation.capsule(radius=0.03, height=0.3, count=[16, 16])
    loose = fit_spheres(mesh, SphereFitConfig(offset=0.03, spacing=0.006, cache=False))
    tight = fit_spheres(mesh, SphereFitConfig(offset=0.008, spacing=0.006, cache=False))
    assert len(tight.spheres) > len(loose.spheres)
    assert tight.report.excess_ratio < loose.report.excess_ratio
    assert tight.report.protrusion_bound <= 0.001 + 1e-9


def test_certificate_bounds_the_true_protrusion():
    """The certified bound is never below the protrusion of very dense samples, and a sphere
    set missing a corner of a square is caught."""
    square = trimesh.Trimesh(
        vertices=[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], faces=[[0, 1, 2], [0, 2, 3]]
    )
    spheres = np.array([[0.5, 0.5, 0.0, 0.68]])  # corners are at 0.7071
    P, T, _ = surface_subdivision(square.vertices, square.faces, 0.05)
    bound = certified_protrusion(P[T], spheres)
    assert bound >= np.sqrt(0.5) - 0.68 - 1e-9
    assert bound <= np.sqrt(0.5) - 0.68 + 0.05
    assert certified_protrusion(P[T], np.array([[0.5, 0.5, 0.0, 0.71]])) == 0.0


def test_winding_number_matches_trimesh_contains():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.15, 0.15, size=(1000, 3))
    w = winding_number(pts, mesh.vertices, mesh.faces)
    inside = np.abs(w) > 0.5
    assert (inside == mesh.contains(pts)).mean() > 0.999
    assert np.allclose(np.abs(w[inside]), 1.0, atol=1e-3)


def test_evaluate_detects_non_conservative_spheres():
    mesh = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    report = evaluate_spheres(mesh, np.array([[0, 0, 0, 0.1]]))  # misses the corners
    assert report.max_protrusion == pytest.approx(np.sqrt(3) * 0.1 - 0.1, abs=2e-3)
    assert report.protrusion_bound >= report.max_protrusion
    assert 0 < report.uncovered_volume < report.mesh_volume
    assert report.mesh_volume == pytest.approx(0.008, rel=0.02)


def test_fit_is_cached_and_deterministic(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHPLAN_CACHE", str(tmp_path))
    mesh = trimesh.creation.box(extents=(0.1, 0.2, 0.05))
    first = fit_spheres(mesh)
    assert len(list((tmp_path / "spheres").glob("*.json"))) == 1
    second = fit_spheres(mesh)
    assert np.array_equal(first.spheres, second.spheres)
    fresh = fit_spheres(mesh, SphereFitConfig(cache=False))
    assert np.allclose(first.spheres, fresh.spheres)
    moved = mesh.copy()
    moved.apply_translation([0.01, 0, 0])
    fit_spheres(moved)
    assert len(list((tmp_path / "spheres").glob("*.json"))) == 2


def test_bad_fit_input():
    with pytest.raises(InputError, match="tolerance"):
        SphereFitConfig(tolerance=-1.0)
    with pytest.raises(InputError, match="offset"):
        SphereFitConfig(offset=0.0)
    with pytest.raises(InputError, match="Trimesh"):
        fit_spheres(np.zeros((3, 3)))
