"""The MoveIt PlanningScene / MotionPlanRequest readers, on shared MotionBenchMaker files."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import yaml

import torchplan as tp
from torchplan.world import SceneError, read_motion_plan_request, read_planning_scene

BOX_SCENE = "data/mbm/panda/box_panda/scene0001.yaml"


def test_box_scene_loads_with_poses(shared):
    world = tp.World.from_moveit_scene(shared / BOX_SCENE)
    raw = yaml.safe_load((shared / BOX_SCENE).read_text())["world"]["collision_objects"]
    assert int(world.counts["cuboids"][0]) == 6 and int(world.counts["cylinders"][0]) == 1
    assert len(raw) == 7
    can = next(o for o in raw if o["id"] == "Can1")
    centre = torch.tensor([can["primitive_poses"][0]["position"]])
    height, radius = can["primitives"][0]["dimensions"]
    # the can's centre is inside it, radius deep (its radius is smaller than its half height)
    assert world.distance(centre).item() == pytest.approx(-radius, abs=1e-6)
    assert world.cylinders[0, 7:9].tolist() == pytest.approx([height, radius])
    # a point just above the can's top, along its (tilted-about-z only) axis
    above = centre + torch.tensor([[0.0, 0.0, height / 2 + 0.01]])
    assert world.distance(above).item() == pytest.approx(0.01, abs=1e-5)


def test_box_orientation_is_applied(shared):
    raw = yaml.safe_load((shared / BOX_SCENE).read_text())["world"]["collision_objects"]
    cap = next(o for o in raw if o["id"] == "side_cap")  # tilted, not only about z
    world = tp.World.from_moveit_scene(shared / BOX_SCENE, dtype=torch.float64)
    pose = cap["primitive_poses"][0]
    x, y, z, w = pose["orientation"]
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    normal = rot[:, 2]  # the cap is 4 cm thick along its local z
    p = np.asarray(pose["position"]) + 0.07 * normal
    assert world.distance(torch.tensor(p[None])).item() == pytest.approx(0.05, abs=1e-9)


def test_every_shared_scene_loads(shared):
    scenes = sorted((shared / "data/mbm/panda").glob("*/scene00[0-4]1.yaml"))
    assert len(scenes) == 35
    for path in scenes:
        world = tp.World.from_moveit_scene(path)
        assert int(world.counts["cuboids"][0] + world.counts["cylinders"][0]) > 0


def test_request_reader(shared):
    req = read_motion_plan_request(shared / "data/mbm/panda/box_panda/request0001.yaml")
    names = [f"panda_joint{i}" for i in range(1, 8)]
    assert req.start_for(names) == pytest.approx([0, -0.785, 0, -2.356, 0, 1.571, 0.785])
    assert req.goal_for(names)[0] == pytest.approx(0.4534448383669427)
    assert req.group_name == "panda_arm"
    with pytest.raises(SceneError, match="no value for joints"):
        req.goal_for(["panda_joint9"])


def _write(tmp_path, text: str):
    path = tmp_path / "scene.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("world: [1, 2", "not valid YAML"),
        ("- just a list", "expected a mapping"),
        (
            "world:\n  collision_objects:\n    - id: a\n      primitives: [{type: cone, "
            "dimensions: [1, 1]}]\n      primitive_poses: [{position: [0, 0, 0]}]",
            "unsupported primitive type",
        ),
        (
            "world:\n  collision_objects:\n    - id: a\n      primitives: [{type: box, "
            "dimensions: [1, 1]}]\n      primitive_poses: [{position: [0, 0, 0]}]",
            "expected 3 finite numbers",
        ),
        (
            "world:\n  collision_objects:\n    - id: a\n      primitives: [{type: box, "
            "dimensions: [1, 1, 1]}]\n      primitive_poses: []",
            "as many primitive_poses",
        ),
        (
            "world:\n  collision_objects:\n    - id: a\n      primitives: [{type: box, "
            "dimensions: [1, 1, 1]}]\n      primitive_poses: [{orientation: [0, 0, 0, 0]}]",
            "quaternion is zero",
        ),
        (
            "world:\n  collision_objects:\n    - id: a\n      primitives: [{type: sphere, "
            "dimensions: [-1]}]\n      primitive_poses: [{position: [0, 0, 0]}]",
            "sizes >= 0",
        ),
    ],
)
def test_malformed_scene_files(tmp_path, text, match):
    with pytest.raises(SceneError, match=match):
        tp.World.from_moveit_scene(_write(tmp_path, text))


def test_missing_files_and_bad_requests(tmp_path):
    with pytest.raises(SceneError, match="no such file"):
        tp.World.from_moveit_scene(tmp_path / "nope.yaml")
    with pytest.raises(SceneError, match="start_state"):
        read_motion_plan_request(_write(tmp_path, "goal_constraints: []"))
    assert issubclass(SceneError, tp.errors.InputError)


def test_object_pose_composes_with_primitive_pose(tmp_path):
    text = (
        "world:\n  collision_objects:\n    - id: a\n      pose: {position: [1, 0, 0], "
        "orientation: [0, 0, 0.7071067811865476, 0.7071067811865476]}\n"
        "      primitives: [{type: sphere, dimensions: [0.1]}]\n"
        "      primitive_poses: [{position: [0.5, 0, 0]}]\n"
    )
    kwargs = read_planning_scene(_write(tmp_path, text))
    np.testing.assert_allclose(kwargs["spheres"], [[1.0, 0.5, 0.0, 0.1]], atol=1e-12)
