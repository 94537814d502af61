"""Non-finite geometry is a collision or an error, never free space."""

from __future__ import annotations

import pytest
import torch

import torchplan as tp
from torchplan.errors import InputError, NonFiniteError, SphereSpecError, URDFError

ARM = """<?xml version="1.0"?>
<robot name="arm">
  <link name="base"><collision><geometry><sphere radius="0.05"/></geometry></collision></link>
  <link name="tip">
    <collision><origin xyz="{tip}"/><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <joint name="j" type="revolute">
    <parent link="base"/><child link="tip"/><origin xyz="{joint}"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
</robot>
"""


def _arm(tip: str = "0.3 0 0", joint: str = "0 0 0.1") -> str:
    return ARM.format(tip=tip, joint=joint)


@pytest.mark.parametrize(
    ("tip", "joint"),
    [("nan 0 0", "0 0 0.1"), ("0.3 0 0", "nan 0 0"), ("1e39 0 0", "0 0 0.1"), ("0 0 0", "0 inf 0")],
)
def test_urdf_origins_must_be_finite(tip, joint):
    with pytest.raises(URDFError, match="origin"):
        tp.Robot.from_urdf(_arm(tip, joint), spheres="auto")


def test_sphere_rows_must_be_finite_and_in_range():
    for bad in ([[0.0, 0.0, 0.0, float("nan")]], [[1e39, 0.0, 0.0, 0.1]], [[0, 0, 0, -1.0]]):
        with pytest.raises(SphereSpecError):
            tp.Robot.from_urdf(_arm(), spheres={"tip": bad})


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_world_rows_checked_after_the_cast(dtype):
    """1e39 is finite in float64 and inf in float32: both are rejected (too large to square)."""
    with pytest.raises(NonFiniteError, match="cuboids"):
        tp.World(cuboids=[[1e39, 0, 0, 0, 0, 0, 1, 1, 1, 1]], dtype=dtype)
    with pytest.raises(NonFiniteError, match="spheres"):
        tp.World(spheres=[[0, 0, float("nan"), 0.1]], dtype=dtype)
    with pytest.raises(NonFiniteError, match="points"):
        tp.World(points=[[0, 0, float("inf")]], dtype=dtype)


def test_world_meshes_checked():
    import numpy as np
    import trimesh

    mesh = trimesh.creation.box()
    mesh.vertices = np.asarray(mesh.vertices) * np.array([1.0, 1.0, 1e39])
    with pytest.raises(InputError, match="meshes"):
        tp.World(meshes=[mesh])


class _NaNArm:
    """A two-sphere robot whose spheres turn NaN where q[0] > 0 (geometry gone bad)."""

    dof = 1

    def __init__(self):
        self.lower, self.upper = torch.tensor([-1.0]), torch.tensor([1.0])
        self.continuous = torch.tensor([False])
        self.sphere_links = torch.tensor([0, 1])
        self.self_collision_pairs = torch.tensor([[0, 1]])
        self.dtype, self.device = torch.float32, torch.device("cpu")

    def to(self, device=None, dtype=None):
        return self

    def spheres(self, q):
        centres = torch.stack([q.new_zeros(q.shape[0], 3), q.new_zeros(q.shape[0], 3)], 1)
        centres[:, 1, 0] = 5.0 + q[:, 0]  # far from the base: no self collision
        s = torch.cat([centres, torch.full_like(centres[..., :1], 0.1)], -1)
        return torch.where((q[:, :1] > 0)[:, :, None], torch.nan, s)


@pytest.mark.parametrize("broadphase", [False, True])
def test_nan_spheres_collide(broadphase):
    world = tp.World(cuboids=[[20.0, 0, 0, 0, 0, 0, 1, 1, 1, 1]])  # far from every sphere
    config = tp.CheckerConfig(broadphase=broadphase, broadphase_min_spheres=1)
    checker = tp.CollisionChecker(_NaNArm(), world, config=config)
    q = torch.tensor([[-0.5], [0.5], [-0.2], [0.9]])
    assert checker.is_valid(q).tolist() == [True, False, True, False]
    d = checker.distance(q)
    assert bool((d[[0, 2]] > 0).all()) and bool((d[[1, 3]] == -torch.inf).all())
    # the motion from a good to a bad configuration is not valid either
    assert checker.is_motion_valid(q[:1], q[1:2], 0.1).tolist() == [False]


def test_nan_spheres_collide_with_self_pairs_only():
    checker = tp.CollisionChecker(_NaNArm(), tp.World())
    q = torch.tensor([[-0.5], [0.5]])
    assert checker.is_valid(q).tolist() == [True, False]
