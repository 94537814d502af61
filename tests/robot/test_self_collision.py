"""Self-collision pairs: SRDF disabled pairs, rigid and adjacent links, the never/always rule."""

from __future__ import annotations

import itertools

import pytest
import torch

from torchplan.robot import Robot, URDFError
from torchplan.robot._urdf import parse_srdf_disabled

ARM_URDF = """<robot name="arm">
  <link name="base"/><link name="mid"/><link name="tip"/><link name="far"/>
  <link name="twin"/><link name="twin2"/><link name="plate"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="mid"/>
    <axis xyz="0 0 1"/><limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="mid"/><child link="tip"/>
    <origin xyz="0.6 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="base"/><child link="far"/>
    <origin xyz="0 0 -2"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="j4" type="revolute"><parent link="mid"/><child link="twin"/>
    <origin xyz="0.3 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="j5" type="revolute"><parent link="twin"/><child link="twin2"/>
    <axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="fix" type="fixed"><parent link="tip"/><child link="plate"/>
    <origin xyz="0.55 0 0"/></joint>
</robot>"""

ARM_SPHERES = {
    "base": [[0.0, 0.0, 0.0, 0.1]],
    "mid": [[0.3, 0.0, 0.0, 0.05]],
    "tip": [[0.5, 0.0, 0.0, 0.08]],  # can swing back onto the base
    "far": [[0.0, 0.0, 0.0, 0.1]],  # 2 m below: never touches anything but the base
    "twin": [[0.0, 0.0, 0.0, 0.03]],
    "twin2": [[0.0, 0.0, 0.0, 0.05]],  # on mid's sphere in every configuration
    "plate": [[0.0, 0.0, 0.0, 0.03]],  # rigid with tip
}


@pytest.fixture()
def arm(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(ARM_URDF)
    return path


def _link_pairs(robot: Robot) -> set[tuple[str, str]]:
    names = robot.link_names
    links = robot.sphere_links[robot.self_collision_pairs]
    return {tuple(sorted((names[int(a)], names[int(b)]))) for a, b in links.tolist()}


def test_sampling_rule(arm):
    with pytest.warns(UserWarning, match="mid-twin2"):  # an always-colliding pair is reported
        robot = Robot.from_urdf(arm, spheres=ARM_SPHERES)
    skipped = {tuple(sorted(k)): v for k, v in robot.self_collision.skipped.items()}
    assert skipped[("plate", "tip")] == "rigid"
    assert skipped[("base", "mid")] == "adjacent"
    assert skipped[("base", "far")] == "adjacent"
    assert skipped[("mid", "tip")] == "adjacent"
    assert skipped[("far", "tip")] == "never"
    assert skipped[("far", "mid")] == "never"
    assert skipped[("mid", "twin2")] == "always"
    assert ("base", "tip") in _link_pairs(robot)
    assert ("base", "plate") in _link_pairs(robot)
    pairs = robot.self_collision_pairs
    assert pairs.dtype == torch.int64 and pairs.shape[1] == 2
    assert (pairs[:, 0] < pairs[:, 1]).all()
    assert len(set(map(tuple, pairs.tolist()))) == len(pairs)


def test_sampling_rule_is_deterministic(arm):
    with pytest.warns(UserWarning, match="mid-twin2"):
        a = Robot.from_urdf(arm, spheres=ARM_SPHERES, seed=3)
    with pytest.warns(UserWarning, match="mid-twin2"):
        b = Robot.from_urdf(arm, spheres=ARM_SPHERES, seed=3)
    assert torch.equal(a.self_collision_pairs, b.self_collision_pairs)
    none = Robot.from_urdf(arm, spheres=ARM_SPHERES, self_collision_samples=0)
    # without sampling only rigid and adjacent pairs are skipped
    assert ("far", "tip") in _link_pairs(none)


def test_srdf_pairs(panda_dir, panda_published):
    robot = panda_published
    disabled = {
        tuple(sorted(p)) for p in parse_srdf_disabled(panda_dir / "panda.srdf", robot.link_names)
    }
    with_spheres = sorted({robot.link_names[int(k)] for k in robot.sphere_links})
    rigid = {"panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger"}
    expected = {
        tuple(sorted(p))
        for p in itertools.combinations(with_spheres, 2)
        if tuple(sorted(p)) not in disabled and not set(p) <= rigid
    }
    assert _link_pairs(robot) == expected
    counts = torch.bincount(robot.sphere_links, minlength=len(robot.link_names))
    idx = {name: i for i, name in enumerate(robot.link_names)}
    assert len(robot.self_collision_pairs) == sum(
        int(counts[idx[a]] * counts[idx[b]]) for a, b in expected
    )


def test_bad_srdf(tmp_path, arm):
    srdf = tmp_path / "arm.srdf"
    srdf.write_text("<robot")
    with pytest.raises(URDFError, match="does not parse"):
        Robot.from_urdf(arm, spheres=ARM_SPHERES, srdf=srdf)
    with pytest.raises(URDFError, match="no such file"):
        Robot.from_urdf(arm, spheres=ARM_SPHERES, srdf=tmp_path / "absent.srdf")
