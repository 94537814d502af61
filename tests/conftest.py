"""Shared fixtures: devices to sweep, the shared data folder, and the ``slow`` marker."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from torchplan._paths import shared_dir

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", help="also run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


_DEVICE_PARAMS = [pytest.param(d, marks=[pytest.mark.cuda] if d == "cuda" else []) for d in DEVICES]


@pytest.fixture(params=_DEVICE_PARAMS)
def device(request) -> torch.device:
    """Every available device: cpu, and cuda when present."""
    return torch.device(request.param)


@pytest.fixture(scope="session")
def shared() -> Path:
    """The shared data folder (``$TORCHPLAN_SHARED`` or ``../shared``); skips when absent."""
    path = shared_dir()
    if path is None:
        pytest.skip("shared data not found: set TORCHPLAN_SHARED")
    return path
