"""Sphere sources: spherized URDF, cuRobo-layout YAML, a mapping, "auto"; YAML round trip; bad
sphere specs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from torchplan.robot import Robot, SphereSpecError, UnknownLinkError
from torchplan.robot._fit import SphereFitConfig
from torchplan.robot._spheres import read_sphere_file, write_sphere_yaml

FAST_FIT = SphereFitConfig(tolerance=0.001, spacing=0.008, refine_steps=20)


def test_spherized_urdf_source(panda_dir, panda_published):
    model = read_sphere_file(panda_dir / "panda_spherized.urdf")
    assert sum(len(v) for v in model.values()) == 59
    assert model["panda_link0"].tolist() == [[0.0, 0.0, 0.05, 0.08]]
    # the spherized URDF is itself a robot whose "auto" spheres are its own
    direct = Robot.from_urdf(panda_dir / "panda_spherized.urdf")
    assert torch.equal(direct.spheres_local, panda_published.spheres_local)
    assert torch.equal(direct.sphere_links, panda_published.sphere_links)


def test_yaml_round_trip(tmp_path, panda_dir, panda_published):
    model = panda_published.sphere_model()
    path = tmp_path / "spheres.yml"
    write_sphere_yaml(path, model, header="test header\nsecond line")
    text = path.read_text()
    assert text.startswith("# test header\n# second line\ncollision_spheres:")
    back = read_sphere_file(path)
    assert list(back) == list(model)
    for link in model:
        assert np.allclose(back[link][:, :3], model[link][:, :3], atol=1e-6)
        # radii are rounded up, never down: conservative stays conservative
        assert (back[link][:, 3] >= model[link][:, 3]).all()
        assert np.allclose(back[link][:, 3], model[link][:, 3], atol=3e-6)
    robot = Robot.from_urdf(panda_dir / "panda.urdf", spheres=path)
    assert robot.num_spheres == 59


def test_curobo_nested_yaml(tmp_path, toy_urdf):
    spheres = tmp_path / "spheres.yml"
    spheres.write_text(
        "collision_spheres:\n  arm:\n    - center: [0.1, 0.0, 0.0]\n      radius: 0.05\n"
    )
    cfg = tmp_path / "robot.yml"
    cfg.write_text("robot_cfg:\n  kinematics:\n    collision_spheres: spheres.yml\n")
    robot = Robot.from_urdf(toy_urdf, spheres=cfg)
    assert robot.num_spheres == 1
    assert robot.link_names[int(robot.sphere_links[0])] == "arm"


def test_mapping_source_and_sphere_order(toy_urdf):
    spheres = {
        "tip": [[0.0, 0.0, 0.0, 0.01]],
        "base": torch.tensor([[0.0, 0.0, 0.0, 0.1], [0.1, 0.0, 0.0, 0.1]]),
        "arm": np.array([[0.1, 0.0, 0.0, 0.02]]),
    }
    robot = Robot.from_urdf(toy_urdf, spheres=spheres)
    assert robot.num_spheres == 4
    names = [robot.link_names[int(k)] for k in robot.sphere_links]
    assert names == ["base", "base", "arm", "tip"]  # grouped by link, in link order
    assert robot.sphere_model()["base"].shape == (2, 4)


def test_auto_spheres_on_primitives_are_conservative(toy_urdf):
    robot = Robot.from_urdf(toy_urdf, spheres="auto", fit_config=FAST_FIT)
    model = robot.sphere_model()
    assert set(model) == {"base", "slider", "arm", "tip", "follower"}
    # a sphere primitive is kept exactly
    assert model["tip"].tolist() == [[0.02, 0.0, 0.0, 0.04]]
    for link, mesh in robot.collision_meshes.items():
        if link == "tip":
            continue
        pts, _ = trimesh.sample.sample_surface(mesh, 5000, seed=0)
        pts = np.concatenate([pts, mesh.vertices])
        s = model[link]
        gap = (np.linalg.norm(pts[:, None] - s[None, :, :3], axis=-1) - s[None, :, 3]).min(1)
        assert gap.max() <= FAST_FIT.tolerance + 1e-9, link


def test_bad_sphere_specs(tmp_path, toy_urdf):
    with pytest.raises(UnknownLinkError, match="elbow"):
        Robot.from_urdf(toy_urdf, spheres={"elbow": [[0, 0, 0, 0.1]]})
    bad = tmp_path / "bad.yml"
    bad.write_text("collision_spheres:\n  elbow:\n    - center: [0, 0, 0]\n      radius: 0.1\n")
    with pytest.raises(UnknownLinkError, match="elbow"):
        Robot.from_urdf(toy_urdf, spheres=bad)
    bad.write_text("collision_spheres:\n  arm:\n    - center: [0, 0, 0]\n      radius: -0.1\n")
    with pytest.raises(SphereSpecError, match="radius"):
        Robot.from_urdf(toy_urdf, spheres=bad)
    bad.write_text("collision_spheres:\n  arm:\n    - centre: [0, 0]\n")
    with pytest.raises(SphereSpecError, match="center"):
        Robot.from_urdf(toy_urdf, spheres=bad)
    bad.write_text("just: [a, list")
    with pytest.raises(SphereSpecError, match="YAML"):
        Robot.from_urdf(toy_urdf, spheres=bad)
    with pytest.raises(SphereSpecError, match="does not exist"):
        Robot.from_urdf(toy_urdf, spheres=tmp_path / "absent.yml")
    with pytest.raises(SphereSpecError, match=r"\(K, 4\)"):
        Robot.from_urdf(toy_urdf, spheres={"arm": [[0, 0, 0]]})
    with pytest.raises(SphereSpecError):
        Robot.from_urdf(toy_urdf, spheres=3.0)
    # a URDF with non-sphere collision geometry is not a sphere file
    with pytest.raises(SphereSpecError, match="non-sphere"):
        Robot.from_urdf(toy_urdf, spheres=toy_urdf)
