"""Fixtures of the robot tests: the shared Panda files, loaded robots (session-scoped)."""

from __future__ import annotations

import pytest

from torchplan.robot import Robot


@pytest.fixture(scope="session")
def panda_dir(shared):
    return shared / "data" / "robots" / "panda"


@pytest.fixture(scope="session")
def panda_published(panda_dir) -> Robot:
    """The shared Panda with the published 59-sphere model and the SRDF."""
    return Robot.from_urdf(
        panda_dir / "panda.urdf",
        spheres=panda_dir / "panda_spherized.urdf",
        srdf=panda_dir / "panda.srdf",
    )
