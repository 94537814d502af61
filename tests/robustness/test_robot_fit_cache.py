"""The sphere-fit cache is checked when read: a tampered or corrupt entry is refitted, with a
log line, never returned; an unwritable cache is logged and costs only time."""

from __future__ import annotations

import json
import logging
import os

import numpy as np
import pytest
import trimesh

import torchplan as tp
from torchplan.robot import SphereFitConfig, fit_spheres

MESH = trimesh.creation.box(extents=(0.12, 0.05, 0.04))
CONFIG = SphereFitConfig(spacing=0.008, refine_steps=10)


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHPLAN_CACHE", str(tmp_path))
    fit = fit_spheres(MESH, CONFIG)
    (entry,) = (tmp_path / "spheres").glob("*.json")
    return entry, fit


def _tamper(data: dict, how: str) -> dict:
    spheres = data["spheres"]
    if how == "nan":
        spheres[0][0] = float("nan")
    elif how == "negative_radius":
        spheres[0][3] = -0.01
    elif how == "zero_radius":
        spheres[-1][3] = 0.0
    elif how == "far_away":
        spheres[0][:3] = [5.0, 0.0, 0.0]
    elif how == "huge":
        spheres[0][3] = 50.0
    elif how == "count":
        spheres.pop()
    elif how == "empty":
        data["spheres"] = []
        data["report"]["num_spheres"] = 0
    elif how == "report_nan":
        data["report"]["protrusion_bound"] = float("nan")
    elif how == "loose_bound":
        data["report"]["protrusion_bound"] = 1.0
    elif how == "other_tolerance":
        data["report"]["tolerance"] = 0.5
    return data


TAMPERED = [
    "nan",
    "negative_radius",
    "zero_radius",
    "far_away",
    "huge",
    "count",
    "empty",
    "report_nan",
    "loose_bound",
    "other_tolerance",
]


@pytest.mark.parametrize("how", TAMPERED)
def test_a_tampered_entry_is_refitted(cache, how, caplog):
    entry, fit = cache
    entry.write_text(json.dumps(_tamper(json.loads(entry.read_text()), how), allow_nan=True))
    with caplog.at_level(logging.WARNING, logger="torchplan"):
        again = fit_spheres(MESH, CONFIG)
    assert np.array_equal(again.spheres, fit.spheres)
    assert any("refused" in r.getMessage() and str(entry) in r.getMessage() for r in caplog.records)
    # the refit overwrote the entry: read back silently now
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="torchplan"):
        assert np.array_equal(fit_spheres(MESH, CONFIG).spheres, fit.spheres)
    assert not caplog.records


@pytest.mark.parametrize(
    "text", ["", "{", "[1, 2]", '{"spheres": [[0, 0, 0, 1]]}', '{"spheres": "x", "report": {}}']
)
def test_a_corrupt_entry_is_refitted(cache, text, caplog):
    entry, fit = cache
    entry.write_text(text)
    with caplog.at_level(logging.WARNING, logger="torchplan"):
        again = fit_spheres(MESH, CONFIG)
    assert np.array_equal(again.spheres, fit.spheres)
    assert any(str(entry) in r.getMessage() for r in caplog.records)


def test_the_auto_path_refits_a_tampered_entry(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("TORCHPLAN_CACHE", str(tmp_path / "cache"))
    urdf = (
        '<robot name="r"><link name="body"><collision><geometry><box size="0.12 0.05 0.04"/>'
        "</geometry></collision></link></robot>"
    )
    first = tp.Robot.from_urdf(urdf, spheres="auto", fit_config=CONFIG).sphere_model()["body"]
    (entry,) = (tmp_path / "cache" / "spheres").glob("*.json")
    entry.write_text(json.dumps(_tamper(json.loads(entry.read_text()), "nan"), allow_nan=True))
    with caplog.at_level(logging.WARNING, logger="torchplan"):
        robot = tp.Robot.from_urdf(urdf, spheres="auto", fit_config=CONFIG)
    np.testing.assert_array_equal(robot.sphere_model()["body"], first)
    assert any("refused" in r.getMessage() for r in caplog.records)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_an_unwritable_cache_is_logged(tmp_path, monkeypatch, caplog):
    root = tmp_path / "ro"
    root.mkdir()
    root.chmod(0o500)
    monkeypatch.setenv("TORCHPLAN_CACHE", str(root))
    with caplog.at_level(logging.WARNING, logger="torchplan"):
        fit = fit_spheres(MESH, CONFIG)
    assert len(fit.spheres) >= 1
    assert any("cannot write" in r.getMessage() for r in caplog.records)


def test_a_cache_path_that_is_a_file_is_logged(tmp_path, monkeypatch, caplog):
    """Works as root too: the cache folder's place is taken by a file."""
    blocker = tmp_path / "cache"
    blocker.write_text("not a folder")
    monkeypatch.setenv("TORCHPLAN_CACHE", str(blocker))
    with caplog.at_level(logging.WARNING, logger="torchplan"):
        fit = fit_spheres(MESH, CONFIG)
    assert len(fit.spheres) >= 1
    assert any("cannot write" in r.getMessage() for r in caplog.records)
