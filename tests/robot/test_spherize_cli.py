"""``torchplan spherize``: fits, reports, writes a YAML that loads back; bad input exits 2."""

from __future__ import annotations

import numpy as np

from torchplan.cli import main as cli_main
from torchplan.robot import Robot
from torchplan.robot._spheres import read_sphere_file, write_sphere_yaml

SMALL_URDF = """<robot name="small">
  <link name="base"><collision><geometry><box size="0.2 0.1 0.05"/></geometry></collision></link>
  <link name="arm"><collision><geometry><sphere radius="0.05"/></geometry></collision></link>
  <joint name="j" type="revolute"><parent link="base"/><child link="arm"/>
    <origin xyz="0 0 0.2"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>"""


def test_spherize_writes_a_loadable_conservative_model(tmp_path, capsys):
    urdf = tmp_path / "small.urdf"
    urdf.write_text(SMALL_URDF)
    out = tmp_path / "small_spheres.yml"
    other = tmp_path / "one.yml"
    write_sphere_yaml(other, {"base": np.array([[0.0, 0.0, 0.0, 0.1]])})
    argv = ["spherize", str(urdf), "-o", str(out), "--spacing", "0.01"]
    code = cli_main([*argv, "--compare", str(other), "--json", str(tmp_path / "r.json")])
    text = capsys.readouterr().out
    assert code == 0
    assert "fitted" in text and "one.yml" in text and "bound_mm" in text
    model = read_sphere_file(out)
    assert set(model) == {"base", "arm"}
    robot = Robot.from_urdf(urdf, spheres=out)
    assert robot.num_spheres == sum(len(v) for v in model.values())
    assert out.read_text().startswith("# Sphere model of 'small'")


def test_spherize_bad_input(tmp_path, capsys):
    assert cli_main(["spherize", str(tmp_path / "absent.urdf")]) == 2
    assert "no such file" in capsys.readouterr().err
    empty = tmp_path / "empty.urdf"
    empty.write_text('<robot name="e"><link name="a"/></robot>')
    assert cli_main(["spherize", str(empty)]) == 2
    assert "no collision geometry" in capsys.readouterr().err


def test_spherize_link_offset_tightens_one_link(tmp_path, capsys):
    urdf = tmp_path / "small.urdf"
    urdf.write_text(SMALL_URDF)
    loose, tight = tmp_path / "loose.yml", tmp_path / "tight.yml"
    base = ["spherize", str(urdf), "--spacing", "0.01"]
    assert cli_main([*base, "-o", str(loose)]) == 0
    assert cli_main([*base, "-o", str(tight), "--link-offset", "base=0.012"]) == 0
    capsys.readouterr()
    a, b = read_sphere_file(loose), read_sphere_file(tight)
    np.testing.assert_allclose(a["arm"], b["arm"])  # untouched link: same fit
    assert len(b["base"]) > len(a["base"])  # a smaller offset needs more, smaller spheres
    assert "base 0.012 m" in tight.read_text()


def test_spherize_link_offset_bad_input(tmp_path, capsys):
    urdf = tmp_path / "small.urdf"
    urdf.write_text(SMALL_URDF)
    assert cli_main(["spherize", str(urdf), "--link-offset", "base"]) == 2
    assert "--link-offset expects LINK=METRES" in capsys.readouterr().err
    assert cli_main(["spherize", str(urdf), "--link-offset", "hand=0.01"]) == 2
    err = capsys.readouterr().err
    assert "hand" in err and "base" in err
    assert cli_main(["spherize", str(urdf), "--link-offset", "base=-1"]) == 2
    assert "offset" in capsys.readouterr().err


def test_spherize_shows_progress_link_by_link(tmp_path, capsys):
    urdf = tmp_path / "small.urdf"
    urdf.write_text(SMALL_URDF)
    assert cli_main(["spherize", str(urdf), "--spacing", "0.01"]) == 0
    captured = capsys.readouterr()
    assert "fitting links" in captured.err
    assert "tolerance 1 mm" in captured.out  # the lengths used, stated
    assert cli_main(["spherize", str(urdf), "--spacing", "0.01", "--no-progress"]) == 0
    assert "fitting links" not in capsys.readouterr().err


def test_spherize_mesh_root_refuses_meshes_outside(tmp_path, capsys):
    import trimesh

    robot_dir, outside = tmp_path / "robot", tmp_path / "elsewhere"
    robot_dir.mkdir()
    outside.mkdir()
    trimesh.creation.box(extents=(0.1, 0.1, 0.1)).export(outside / "body.stl")
    urdf = robot_dir / "r.urdf"
    urdf.write_text(
        '<robot name="r"><link name="body"><collision><geometry>'
        '<mesh filename="../elsewhere/body.stl"/></geometry></collision></link></robot>'
    )
    argv = ["spherize", str(urdf), "--spacing", "0.01", "--no-progress"]
    assert cli_main([*argv, "--mesh-root", str(robot_dir)]) == 2
    assert "outside the allowed mesh roots" in capsys.readouterr().err
    assert cli_main(argv) == 0
