"""Robot files that try to reach outside themselves are refused before any parser sees them."""

from __future__ import annotations

import pytest

import torchplan as tp
from torchplan.errors import SphereSpecError, URDFError

XXE = """<?xml version="1.0"?>
<!DOCTYPE robot [<!ENTITY secret SYSTEM "file:///etc/hostname">]>
<robot name="r"><link name="a&secret;"/></robot>
"""
BOMB = """<?xml version="1.0"?>
<!DOCTYPE lolz [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">]>
<robot name="&b;"><link name="a"/></robot>
"""
PLAIN = '<?xml version="1.0"?><robot name="r"><link name="a"/></robot>'


@pytest.mark.parametrize("text", [XXE, BOMB], ids=["external-entity", "entity-expansion"])
def test_urdf_with_a_dtd_is_refused(tmp_path, text):
    with pytest.raises(URDFError, match="DOCTYPE"):
        tp.Robot.from_urdf(text, spheres=None)
    path = tmp_path / "r.urdf"
    path.write_text(text)
    with pytest.raises(URDFError, match="DOCTYPE"):
        tp.Robot.from_urdf(path, spheres=None)


@pytest.mark.parametrize("text", [XXE, BOMB], ids=["external-entity", "entity-expansion"])
def test_srdf_and_sphere_files_with_a_dtd_are_refused(tmp_path, text):
    urdf = tmp_path / "r.urdf"
    urdf.write_text(PLAIN)
    bad = tmp_path / "bad.xml"
    bad.write_text(text)
    with pytest.raises(URDFError, match="DOCTYPE"):
        tp.Robot.from_urdf(urdf, spheres=None, srdf=bad)
    with pytest.raises(SphereSpecError, match="DOCTYPE"):
        tp.Robot.from_urdf(urdf, spheres=bad)
