"""Mesh paths in a URDF confined to given folders: a path outside them is refused with a message
that does not depend on whether a file exists there."""

from __future__ import annotations

import os

import pytest
import trimesh

import torchplan as tp
from torchplan.errors import MeshError, URDFError


def _urdf(filename: str) -> str:
    return (
        '<robot name="r"><link name="body"><collision><geometry>'
        f'<mesh filename="{filename}"/></geometry></collision></link></robot>'
    )


@pytest.fixture()
def layout(tmp_path):
    """tmp/pkg/robot/r.urdf, tmp/pkg/robot/meshes/body.stl; tmp/secret/exists.stl outside."""
    robot = tmp_path / "pkg" / "robot"
    (robot / "meshes").mkdir(parents=True)
    (tmp_path / "secret").mkdir()
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    box.export(robot / "meshes" / "body.stl")
    box.export(tmp_path / "secret" / "exists.stl")
    return tmp_path, robot


def _error(robot_dir, filename, **kwargs) -> str:
    path = robot_dir / "r.urdf"
    path.write_text(_urdf(filename))
    with pytest.raises(MeshError) as info:
        tp.Robot.from_urdf(path, spheres="auto", **kwargs)
    return str(info.value)


ESCAPES = [
    "{root}/secret/{name}",
    "file://{root}/secret/{name}",
    "../../secret/{name}",
    "meshes/../../../secret/{name}",
    "package://robot/../../secret/{name}",
    "package://pkg/../secret/{name}",
]


@pytest.mark.parametrize("pattern", ESCAPES)
def test_paths_outside_the_roots_are_refused_alike(layout, pattern):
    root, robot = layout
    messages = []
    for name in ("exists.stl", "missing.stl"):
        filename = pattern.format(root=root, name=name)
        message = _error(robot, filename, mesh_roots=[robot])
        # refused, or (a package lookup with candidates inside the roots) not found there
        assert "outside the allowed mesh roots" in message or "not found" in message
        assert str(root / "secret") not in message.replace(filename, "<mesh>")
        messages.append(message.replace(name, "<name>"))
    assert messages[0] == messages[1]


def test_a_symbolic_link_out_of_the_roots_is_refused(layout):
    root, robot = layout
    link = robot / "meshes" / "escape.stl"
    try:
        os.symlink(root / "secret" / "exists.stl", link)
    except OSError:  # pragma: no cover - file systems without symbolic links
        pytest.skip("no symbolic links here")
    message = _error(robot, "meshes/escape.stl", mesh_roots=[robot])
    assert "outside the allowed mesh roots" in message


def test_meshes_inside_the_roots_load(layout):
    root, robot = layout
    for filename in ("meshes/body.stl", "package://robot/meshes/body.stl"):
        path = robot / "r.urdf"
        path.write_text(_urdf(filename))
        fitted = tp.Robot.from_urdf(path, spheres="auto", mesh_roots=[robot])
        assert fitted.num_spheres >= 1
    # several roots; a missing file inside them is reported as missing, not as outside
    message = _error(robot, "meshes/absent.stl", mesh_roots=[root / "secret", robot])
    assert "not found" in message and "outside" not in message


def test_without_roots_nothing_is_confined(layout):
    _, robot = layout
    path = robot / "r.urdf"
    path.write_text(_urdf("../../secret/exists.stl"))
    assert tp.Robot.from_urdf(path, spheres="auto").num_spheres >= 1


def test_bad_mesh_roots(layout):
    _, robot = layout
    path = robot / "r.urdf"
    path.write_text(_urdf("meshes/body.stl"))
    with pytest.raises(URDFError, match="mesh_roots"):
        tp.Robot.from_urdf(path, spheres=None, mesh_roots=[])
    with pytest.raises(URDFError, match="mesh_roots"):
        tp.Robot.from_urdf(path, spheres=None, mesh_roots=[3])
