"""The sphere fitter on real meshes: bounded memory in blocks that never change results,
defaults that scale with meshes not in metres, budgets that refuse with the numbers, meshes
that are not watertight."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import torchplan.robot._fit as fit_module
import torchplan.robot._fit_cover as cover_module
import torchplan.robot._fit_surface as surface_module
from torchplan.errors import InputError
from torchplan.robot import SphereFitConfig, evaluate_spheres, fit_spheres
from torchplan.robot._fit import METRE_DIAGONAL, fit_lengths, surface_subdivision
from torchplan.robot._fit_surface import subdivision_size, winding_number

from .meshes import body_mesh


def _dense_gap(mesh: trimesh.Trimesh, spheres: np.ndarray, n: int = 20_000) -> float:
    """Largest distance outside the union over random surface points and every vertex."""
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=2)
    pts = np.concatenate([pts, mesh.vertices])
    gap = np.full(len(pts), np.inf)
    for s in range(0, len(spheres), 32):
        sp = spheres[s : s + 32]
        d = np.linalg.norm(pts[:, None] - sp[None, :, :3], axis=-1) - sp[None, :, 3]
        gap = np.minimum(gap, d.min(1))
    return float(gap.max())


def _holed(mesh: trimesh.Trimesh, fraction: float, seed: int = 0) -> trimesh.Trimesh:
    keep = np.random.default_rng(seed).random(len(mesh.faces)) >= fraction
    return trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)


def test_blocks_never_change_results(monkeypatch):
    """Every blocked loop run with blocks of 7 rows gives the same spheres and report."""
    meshes = [
        trimesh.creation.box(extents=(0.3, 0.1, 0.05)),
        trimesh.creation.cylinder(radius=0.04, height=0.25, sections=24),
    ]
    config = SphereFitConfig(tolerance=0.002, refine_steps=30, cache=False)
    whole = [fit_spheres(m, config) for m in meshes]

    def tiny(*args, **kwargs):
        return 7

    for module in (fit_module, cover_module, surface_module):
        monkeypatch.setattr(module, "rows_per_block", tiny)
    for mesh, want in zip(meshes, whole):
        got = fit_spheres(mesh, config)
        assert np.array_equal(got.spheres, want.spheres)
        assert got.report == want.report


def test_subdivision_covers_the_surface_with_few_pieces():
    """A long thin face gets O(length / spacing) pieces, edges about spacing, area kept."""
    sliver = trimesh.Trimesh([[0, 0, 0], [60, 0, 0], [60, 0.2, 0]], [[0, 1, 2]])
    for mesh, spacing in ((sliver, 0.5), (trimesh.creation.icosphere(2, radius=0.1), 0.01)):
        P, T, owner = surface_subdivision(mesh.vertices, mesh.faces, spacing)
        tri = P[T]
        area = (
            0.5
            * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
        )
        assert area == pytest.approx(mesh.area, rel=1e-9)
        edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=-1)
        assert edges.max() <= np.sqrt(2) * spacing + 1e-9
        assert subdivision_size(mesh.vertices, mesh.faces, spacing) == (len(P), len(T))
        assert owner.shape == (len(P),)
    P, T, _ = surface_subdivision(sliver.vertices, sliver.faces, 0.5)
    strips = int(np.ceil(np.hypot(60, 0.2) / 0.5))  # of one piece: two triangles, one at the apex
    assert len(T) == 2 * strips - 1


def test_defaults_scale_with_meshes_not_in_metres():
    box = trimesh.creation.box(extents=(0.3, 0.1, 0.05))
    metres = fit_lengths(box)
    assert (metres.tolerance, metres.offset, metres.spacing, metres.unit) == (
        0.001,
        0.03,
        0.004,
        1.0,
    )
    big = box.copy()
    big.apply_scale(200.0)  # 60 units long
    diagonal = float(np.linalg.norm(big.extents))
    assert diagonal > METRE_DIAGONAL
    scaled = fit_lengths(big)
    assert scaled.unit == pytest.approx(diagonal)
    assert scaled.tolerance == pytest.approx(1e-3 * diagonal)
    assert scaled.offset == pytest.approx(0.03 * diagonal)
    assert scaled.spacing == pytest.approx(min(4e-3 * diagonal, 60 / 40))
    # given lengths are kept as they are
    given = fit_lengths(big, SphereFitConfig(tolerance=0.5, offset=3.0, spacing=1.0))
    assert (given.tolerance, given.offset, given.spacing) == (0.5, 3.0, 1.0)
    # and the report states what was used
    fit = fit_spheres(big, SphereFitConfig(cache=False, refine_steps=10))
    assert fit.report.tolerance == pytest.approx(scaled.tolerance)
    assert fit.report.spacing == pytest.approx(scaled.spacing)
    assert fit.report.unit == pytest.approx(diagonal)
    assert fit.report.protrusion_bound <= fit.report.tolerance + 1e-9
    assert _dense_gap(big, fit.spheres) <= fit.report.tolerance + 1e-9


def test_explicit_settings_over_the_budget_are_refused_with_the_numbers():
    big = trimesh.creation.box(extents=(60.0, 20.0, 10.0))
    with pytest.raises(InputError, match=r"spacing=0\.004.*sub-triangles.*GB.*memory_budget"):
        fit_spheres(big, SphereFitConfig(spacing=0.004, cache=False))
    box = trimesh.creation.box(extents=(0.3, 0.1, 0.05))
    config = SphereFitConfig(spacing=0.003, max_candidates=5000, memory_budget=2e7, cache=False)
    with pytest.raises(InputError, match=r"max_candidates.*pairs.*memory_budget"):
        fit_spheres(box, config)
    with pytest.raises(InputError, match="memory_budget"):
        SphereFitConfig(memory_budget=1e3)


def test_a_default_spacing_is_coarsened_to_fit_the_budget():
    rod = trimesh.creation.box(extents=(1.0, 0.03, 0.03))
    small = SphereFitConfig(memory_budget=1e7, cache=False, refine_steps=10)
    limit = int(small.memory_budget // surface_module.BYTES_PER_SUBTRIANGLE)
    assert subdivision_size(rod.vertices, rod.faces, 0.004)[1] > limit
    lengths = fit_lengths(rod, small)
    assert lengths.spacing > 0.004
    assert subdivision_size(rod.vertices, rod.faces, lengths.spacing)[1] <= limit
    fit = fit_spheres(rod, small)
    assert fit.report.spacing == lengths.spacing
    assert fit.report.protrusion_bound <= 0.001 + 1e-9


@pytest.mark.parametrize(
    "mesh",
    [
        _holed(trimesh.creation.box(extents=(0.2, 0.1, 0.08)), 0.2),
        # an open tube: a cylinder without its caps
        trimesh.Trimesh(
            *(lambda c: (c.vertices, c.faces[np.abs(c.face_normals[:, 2]) < 0.5]))(
                trimesh.creation.cylinder(radius=0.04, height=0.2, sections=32)
            ),
            process=False,
        ),
    ],
    ids=["box-with-holes", "open-tube"],
)
def test_meshes_that_are_not_watertight(mesh):
    assert not mesh.is_watertight
    fit = fit_spheres(mesh, SphereFitConfig(cache=False, refine_steps=20))
    assert fit.report.protrusion_bound <= fit.report.tolerance + 1e-9
    assert _dense_gap(mesh, fit.spheres) <= fit.report.tolerance + 1e-9
    report = evaluate_spheres(mesh, fit.spheres)
    assert report.protrusion_bound <= fit.report.tolerance + 1e-9


def test_winding_number_inside_a_mesh_with_holes():
    """A hole lowers the winding number near itself only: deep inside still reads inside."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    holed = _holed(sphere, 0.05)
    rng = np.random.default_rng(3)
    deep = rng.normal(size=(500, 3))
    deep *= (0.5 * rng.random((500, 1))) / np.linalg.norm(deep, axis=1, keepdims=True)
    outside = rng.normal(size=(500, 3))
    outside *= (1.5 + rng.random((500, 1))) / np.linalg.norm(outside, axis=1, keepdims=True)
    w_in = np.abs(winding_number(deep, holed.vertices, holed.faces))
    w_out = np.abs(winding_number(outside, holed.vertices, holed.faces))
    assert (w_in > 0.5).all() and (w_in > 0.85).mean() > 0.99
    assert (w_out < 0.5).all()


@pytest.mark.slow
def test_default_fit_of_a_60_unit_body():
    """The body of ``tests/robot/meshes.py``: ~3.4k faces, holes, 60 units long."""
    body = body_mesh()
    assert 3000 <= len(body.faces) <= 4000 and not body.is_watertight
    fit = fit_spheres(body, SphereFitConfig(cache=False))
    r = fit.report
    assert r.unit == pytest.approx(float(np.linalg.norm(body.extents)))
    assert r.protrusion_bound <= r.tolerance + 1e-9
    assert _dense_gap(body, fit.spheres, n=100_000) <= r.tolerance + 1e-9
    assert r.uncovered_volume <= 0.01 * r.mesh_volume
