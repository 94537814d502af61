"""Fixtures of the collision tests (helpers in ``collision_helpers.py``)."""

from __future__ import annotations

import pytest
from collision_helpers import FakeArm


@pytest.fixture
def arm():
    return FakeArm()
