"""Built-in robots (Panda) and free-flying bodies."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from torchplan.errors import InputError
from torchplan.robot import Robot, SphereSpecError
from torchplan.robot._builtin import builtin_sphere_file
from torchplan.robot._fit import SphereFitConfig, evaluate_spheres, fit_lengths


def test_builtin_panda_without_shared(builtin_panda, monkeypatch):
    monkeypatch.setenv("TORCHPLAN_SHARED", "/nonexistent")
    robot = Robot.builtin("panda")
    assert robot.dof == 7 and robot.num_spheres == builtin_panda.num_spheres > 0
    assert robot.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    # Franka's published limits
    assert robot.lower[3].item() == pytest.approx(-3.0718)
    assert robot.upper[5].item() == pytest.approx(3.7525)
    assert len(robot.self_collision_pairs) > 0
    assert robot.collision_meshes == {}
    assert "fitted by torchplan spherize" in builtin_sphere_file("panda").read_text()


def test_builtin_panda_fk_matches_shared_urdf(builtin_panda, panda_published):
    q = panda_published.sample(64, torch.Generator().manual_seed(5))
    T_builtin = builtin_panda.forward_kinematics(q)
    T_shared = panda_published.forward_kinematics(q)
    assert builtin_panda.link_names == panda_published.link_names
    for k, name in enumerate(builtin_panda.link_names):
        if name == "panda_grasptarget":  # Franka's TCP offset (0.1034 m) vs 0.105 m there
            continue
        assert torch.allclose(T_builtin[:, k], T_shared[:, k], atol=1e-5), name


def test_builtin_panda_spheres_are_conservative_for_shared_meshes(builtin_panda, panda_dir):
    meshes = Robot.from_urdf(panda_dir / "panda.urdf", spheres=None).collision_meshes
    model = builtin_panda.sphere_model()
    assert set(model) == set(meshes)
    for link, mesh in meshes.items():
        tolerance = fit_lengths(mesh).tolerance  # the default: 1 mm, these meshes are metres
        assert tolerance == 0.001
        report = evaluate_spheres(mesh, model[link], volume_samples=0)
        assert report.protrusion_bound <= tolerance + 1e-6, link


def test_builtin_panda_accepts_the_grasp_goals(builtin_panda, shared):
    """The gripper's tighter fit keeps mesh-free MotionBenchMaker goals valid: over every 7th
    shared problem, 4 of 50 have a start or goal the built-in Panda calls invalid (all 350: 11;
    with the looser 59-sphere fit, 88 of 350 and 9 of these 50)."""
    import torchplan as tp
    from torchplan.scenes import mbm_problems

    entries = mbm_problems(shared / "data" / "mbm" / "panda")[::7]
    assert len(entries) == 50
    invalid = []
    for entry in entries:
        problem = entry.load(robot=builtin_panda)
        ends = torch.stack([problem.start, problem.goal])
        if not bool(tp.CollisionChecker(builtin_panda, problem.world).is_valid(ends).all()):
            invalid.append(entry.name)
    assert len(invalid) <= 5, invalid


def test_unknown_builtin():
    with pytest.raises(InputError, match="known: panda"):
        Robot.builtin("ur5")


def _rot(yaw, pitch, roll):
    cy, sy, cp, sp, cr, sr = (f(a) for a in (yaw, pitch, roll) for f in (math.cos, math.sin))
    Rz = torch.tensor([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]], dtype=torch.float64)
    Ry = torch.tensor([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]], dtype=torch.float64)
    Rx = torch.tensor([[1, 0, 0], [0, cr, -sr], [0, sr, cr]], dtype=torch.float64)
    return Rz @ Ry @ Rx


def test_free_flyer_poses_match_hand_built_rotation():
    spheres = torch.tensor([[0.0, 0.0, 0.0, 0.1], [0.5, -0.2, 0.1, 0.05]])
    robot = Robot.free_flyer(spheres, [[-1, -2, -3], [1, 2, 3]]).to(dtype=torch.float64)
    assert robot.is_free_flyer and robot.dof == 6
    assert robot.joint_names == ["x", "y", "z", "yaw", "pitch", "roll"]
    assert robot.continuous.tolist() == [False, False, False, True, False, True]
    assert robot.lower.tolist() == [-1, -2, -3, -math.pi, -math.pi / 2, -math.pi]
    q = robot.sample(20, torch.Generator().manual_seed(0))
    q[:, 3] *= 2.5  # wrap-around yaw
    got = robot.spheres(q)
    T = robot.forward_kinematics(q)[:, -1]
    for b in range(len(q)):
        R = _rot(*q[b, 3:].tolist())
        expected = spheres[:, :3].double() @ R.T + q[b, :3]
        assert torch.allclose(got[b, :, :3], expected, atol=1e-9)
        assert torch.allclose(T[b, :3, :3], R, atol=1e-9)
    assert len(robot.self_collision_pairs) == 0


def test_free_flyer_from_mesh():
    mesh = trimesh.creation.box(extents=(0.4, 0.1, 0.1))
    config = SphereFitConfig(tolerance=0.001, spacing=0.01, refine_steps=20)
    robot = Robot.free_flyer(mesh, [[0, 0, 0], [1, 1, 1]], fit_config=config)
    assert robot.num_spheres >= 2
    assert robot.collision_meshes["body"] is mesh
    body = robot.sphere_model()["body"]
    gap = np.linalg.norm(mesh.vertices[:, None] - body[None, :, :3], axis=-1) - body[:, 3]
    assert gap.min(1).max() <= config.tolerance + 1e-9


def test_free_flyer_bad_input():
    with pytest.raises(InputError, match=r"\(2, 3\)"):
        Robot.free_flyer(torch.tensor([[0.0, 0, 0, 1]]), [[0, 0], [1, 1]])
    with pytest.raises(InputError, match="min <= max"):
        Robot.free_flyer(torch.tensor([[0.0, 0, 0, 1]]), [[1, 0, 0], [0, 1, 1]])
    with pytest.raises(SphereSpecError):
        Robot.free_flyer(torch.tensor([[0.0, 0, 0]]), [[0, 0, 0], [1, 1, 1]])
    with pytest.raises(SphereSpecError, match="radius"):
        Robot.free_flyer(torch.tensor([[0.0, 0, 0, -1]]), [[0, 0, 0], [1, 1, 1]])
    with pytest.raises(InputError, match="cannot read"):
        Robot.free_flyer("/nonexistent/piano.stl", [[0, 0, 0], [1, 1, 1]])
