"""Fixtures of the dataset tests: a small Maze2D dataset generated once in this process."""

from __future__ import annotations

import pytest

from .helpers import small_config


@pytest.fixture(scope="session")
def reference(tmp_path_factory):
    """(root, config, report) of :func:`small_config` generated in this process."""
    pytest.importorskip("minari")
    pytest.importorskip("h5py")
    from torchplan.data import generate

    root = tmp_path_factory.mktemp("reference")
    config = small_config()
    report = generate(root, config, use_ray=False, progress=False)
    return root, config, report
