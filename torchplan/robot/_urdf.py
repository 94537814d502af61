"""Reading robot descriptions: URDF (through pytorch-kinematics' parser), collision geometry, SRDF.

The URDF is parsed once by the parser bundled with pytorch-kinematics; the kinematic chain it
builds is the oracle for forward kinematics. From the same parse this module extracts, in plain
float64 numpy, what torchplan's own batched path needs: every link's parent, its joint (type,
axis, origin, limits, mimic) and its ``<collision>`` elements (pytorch-kinematics ignores those),
with ``package://`` and relative mesh paths resolved.

Links are ordered as pytorch-kinematics orders its frames (breadth first from the root), so a
parent always comes before its children.
"""

from __future__ import annotations

import logging
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from torchplan.errors import MAX_COORDINATE, MeshError, UnknownLinkError, URDFError
from torchplan.robot._warn import warn_user

_LOG = logging.getLogger("torchplan")

__all__ = [
    "Geometry",
    "JointInfo",
    "RobotDescription",
    "load_collision_mesh",
    "parse_srdf_disabled",
    "parse_urdf",
    "rpy_matrix",
    "transform",
]

_JOINT_TYPES = {"revolute", "continuous", "prismatic", "fixed"}


def rpy_matrix(rpy: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) as a 3x3 rotation: ``Rz(y) @ Ry(p) @ Rx(r)``."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def transform(xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 homogeneous transform of a URDF ``<origin xyz rpy>``."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return T


def _origin_matrix(origin, where: str = "an <origin>") -> np.ndarray:
    """The 4x4 transform of a parsed ``<origin>``; raises URDFError for NaN, inf or values
    beyond ``MAX_COORDINATE`` (they would pose spheres at NaN, which no check could see)."""
    if origin is None:
        return np.eye(4)
    xyz = origin.xyz if origin.xyz is not None else (0.0, 0.0, 0.0)
    rpy = origin.rpy if origin.rpy is not None else (0.0, 0.0, 0.0)
    values = np.asarray([*xyz, *rpy], dtype=np.float64)
    if (
        values.shape != (6,)
        or not np.isfinite(values).all()
        or np.abs(values).max() > MAX_COORDINATE
    ):
        raise URDFError(
            f"{where} has origin xyz {list(xyz)} rpy {list(rpy)}: expected finite values"
        )
    return transform(xyz, rpy)


@dataclass(frozen=True)
class JointInfo:
    """The joint from a link's parent to the link (the root link has a fixed dummy joint).

    Attributes:
        name: joint name ("" for the root).
        kind: "fixed", "revolute" or "prismatic" ("continuous" joints are revolute with
            ``continuous=True``).
        axis: (3,) unit axis in the joint frame.
        origin: (4, 4) transform parent link -> joint frame (the URDF ``<origin>``).
        lower, upper: limits in rad or m (``-pi, pi`` for continuous joints).
        continuous: wrap-around revolute joint without limits.
        mimic: ``(leader joint name, multiplier, offset)`` or None.
    """

    name: str
    kind: str
    axis: np.ndarray
    origin: np.ndarray
    lower: float = 0.0
    upper: float = 0.0
    continuous: bool = False
    mimic: tuple[str, float, float] | None = None


@dataclass(frozen=True)
class Geometry:
    """One ``<collision>`` element of a link.

    Attributes:
        kind: "mesh", "box", "cylinder" or "sphere".
        origin: (4, 4) transform link -> geometry.
        size: box (3,) extents; cylinder (radius, length); sphere (radius,); mesh (3,) scale.
        filename: the mesh filename as written in the URDF ("" for primitives).
        path: the resolved mesh file, or None when it was not found.
        tried: the paths looked at when resolving a mesh (for the error message).
        mesh_roots: the folders the mesh had to lie in (None: not confined).
    """

    kind: str
    origin: np.ndarray
    size: tuple[float, ...]
    filename: str = ""
    path: Path | None = None
    tried: tuple[str, ...] = ()
    mesh_roots: tuple[Path, ...] | None = None


@dataclass
class RobotDescription:
    """Everything read from a URDF, links in pytorch-kinematics' frame order.

    Attributes:
        name: the robot's name.
        source: where it was read from (a path or "<string>").
        chain: the pytorch-kinematics ``Chain`` (float32, cpu), the FK oracle.
        link_names: (L,) link names; ``parents[i] < i`` for every non-root link.
        parents: (L,) parent link index, -1 for the root.
        joints: (L,) the joint into each link.
        pk_joint_names: the movable joints in the order pytorch-kinematics expects them.
        collisions: link name -> its collision geometry (links without any are absent).
    """

    name: str
    source: str
    chain: object
    link_names: list[str]
    parents: list[int]
    joints: list[JointInfo]
    pk_joint_names: list[str]
    collisions: dict[str, list[Geometry]] = field(default_factory=dict)

    def link_index(self, name: str, what: str) -> int:
        """Index of link ``name``; :class:`UnknownLinkError` naming ``what`` otherwise."""
        try:
            return self.link_names.index(name)
        except ValueError:
            raise UnknownLinkError(
                f"{what}: unknown link {name!r}; the robot {self.name!r} has links "
                f"{', '.join(self.link_names)}"
            ) from None


@contextmanager
def quiet_urdf_parser():
    """Route the chatter of pytorch-kinematics' bundled URDF parser to the ``torchplan`` logger
    (debug level) while parsing, and restore its previous handler after.

    The parser reports through the module attribute ``xml_reflection.core.on_error``, not through
    ``logging``; this is the one place that touches it (a test fails if it disappears).
    """
    import pytorch_kinematics.urdf_parser_py.xml_reflection.core as xml_core

    previous = xml_core.on_error
    xml_core.on_error = lambda message: _LOG.debug("URDF parser: %s", message)
    try:
        yield
    finally:
        xml_core.on_error = previous


def refuse_dtd(data: bytes, source: str, what: str, error: type[Exception] = URDFError) -> bytes:
    """Robot files never need a document type: refuse any ``<!DOCTYPE`` or ``<!ENTITY`` before
    a parser sees it, so no external entity is fetched and no entity expansion can explode."""
    head = data.lower()
    if b"<!doctype" in head or b"<!entity" in head:
        raise error(f"{what}: {source} declares a DOCTYPE or ENTITY, which robot files never need")
    return data


def parse_xml(path: str | os.PathLike, what: str, error: type[Exception] = URDFError):
    """The root element of an XML file (ElementTree), after :func:`refuse_dtd`."""
    try:
        data = Path(path).expanduser().read_bytes()
    except OSError as exc:
        raise error(f"{what}: cannot read {str(path)!r}: {exc.strerror or exc}") from exc
    refuse_dtd(data, repr(str(path)), what, error)
    try:
        return ET.fromstring(data)
    except ET.ParseError as exc:
        raise error(f"{what}: {str(path)!r} does not parse: {exc}") from exc


def _with_axes(data: bytes, joints: set[str]) -> bytes:
    """The URDF with ``<axis xyz="1 0 0"/>`` (the URDF default) added to the named joints."""
    if not joints:
        return data
    root = ET.fromstring(data)
    for joint in root.iter("joint"):
        if joint.get("name") in joints and joint.find("axis") is None:
            ET.SubElement(joint, "axis", xyz="1 0 0")
    return ET.tostring(root)


def _read_bytes(path_or_xml: str | os.PathLike) -> tuple[bytes, str, Path | None]:
    """(xml bytes, source text, folder of the file or None for an xml string)."""
    text = os.fspath(path_or_xml)
    if text.lstrip().startswith("<"):
        return text.encode(), "<string>", None
    path = Path(text).expanduser()
    if not path.is_file():
        raise URDFError(f"Robot.from_urdf(path): no such file {str(path)!r}")
    return path.read_bytes(), str(path), path.resolve().parent


def mesh_root_list(
    mesh_roots: Iterable[str | os.PathLike] | None, what: str
) -> tuple[Path, ...] | None:
    """The allowed mesh folders, resolved (symbolic links followed); None when not confined."""
    if mesh_roots is None:
        return None
    if isinstance(mesh_roots, (str, os.PathLike)):
        mesh_roots = [mesh_roots]
    try:
        roots = tuple(Path(os.fspath(r)).expanduser().resolve() for r in mesh_roots)
    except TypeError:
        raise URDFError(
            f"{what}(mesh_roots): expected a list of folders, got {mesh_roots!r}"
        ) from None
    if not roots:
        raise URDFError(f"{what}(mesh_roots): expected at least one folder, got an empty list")
    return roots


def _within(path: Path, roots: tuple[Path, ...]) -> bool:
    """Whether ``path``, resolved, lies inside one of ``roots`` (resolved already)."""
    resolved = path.resolve()
    return any(resolved == root or root in resolved.parents for root in roots)


def resolve_mesh_path(
    filename: str,
    base_dir: Path | None,
    package_dirs: Mapping[str, str | os.PathLike] | None,
    mesh_roots: tuple[Path, ...] | None = None,
) -> tuple[Path | None, tuple[str, ...]]:
    """Find a mesh named in a URDF: ``package://PKG/REST``, ``file://``, absolute or relative.

    ``package://PKG/REST`` is looked up in ``package_dirs[PKG]``, then ``A/PKG/REST`` and (if ``A``
    is named PKG) ``A/REST`` for the URDF's folder and each folder above it, then every folder
    of ``$ROS_PACKAGE_PATH``, then ``REST`` beside the URDF. With ``mesh_roots`` (resolved
    folders, see :func:`mesh_root_list`), candidates that resolve outside them are dropped
    before the file system is asked about them, and the path returned is the resolved one.
    Returns (path or None, the candidates looked at).
    """
    candidates: list[Path] = []
    if filename.startswith("package://"):
        pkg, _, rest = filename[len("package://") :].partition("/")
        if package_dirs and pkg in package_dirs:
            candidates.append(Path(package_dirs[pkg]) / rest)
        if base_dir is not None:
            for folder in (base_dir, *base_dir.parents):
                candidates.append(folder / pkg / rest)
                if folder.name == pkg:
                    candidates.append(folder / rest)
        for root in filter(None, os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep)):
            candidates.append(Path(root) / pkg / rest)
        if base_dir is not None:
            candidates.append(base_dir / rest)
    else:
        name = filename[len("file://") :] if filename.startswith("file://") else filename
        path = Path(name).expanduser()
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        candidates.append(path)
    if mesh_roots is not None:
        candidates = [c.resolve() for c in candidates if _within(c, mesh_roots)]
    for path in candidates:
        if path.is_file():
            return path, tuple(str(c) for c in candidates)
    return None, tuple(str(c) for c in candidates)


def _collision_geometry(link, base_dir, package_dirs, mesh_roots, what: str) -> list[Geometry]:
    from pytorch_kinematics.urdf_parser_py.urdf import Box, Cylinder, Mesh, Sphere

    out = []
    for col in link.collisions:
        geom = col.geometry
        origin = _origin_matrix(col.origin, f"{what}: link {link.name!r}'s <collision>")
        if isinstance(geom, Mesh):
            scale = geom.scale if geom.scale is not None else (1.0, 1.0, 1.0)
            if np.isscalar(scale):
                scale = (float(scale),) * 3
            if len(scale) != 3 or not all(math.isfinite(v) and 0 < abs(v) < 1e6 for v in scale):
                raise URDFError(
                    f"{what}: link {link.name!r} has a mesh scale {list(scale)}: expected three "
                    "finite non-zero factors"
                )
            path, tried = resolve_mesh_path(geom.filename, base_dir, package_dirs, mesh_roots)
            scale = tuple(map(float, scale))
            out.append(Geometry("mesh", origin, scale, geom.filename, path, tried, mesh_roots))
        elif isinstance(geom, Box):
            out.append(Geometry("box", origin, tuple(map(float, geom.size))))
        elif isinstance(geom, Cylinder):
            out.append(Geometry("cylinder", origin, (float(geom.radius), float(geom.length))))
        elif isinstance(geom, Sphere):
            out.append(Geometry("sphere", origin, (float(geom.radius),)))
        elif geom is None:
            raise URDFError(f"{what}: link {link.name!r} has a <collision> without <geometry>")
        else:
            raise URDFError(
                f"{what}: link {link.name!r} has unsupported collision geometry "
                f"{type(geom).__name__}"
            )
        size = out[-1].size
        if any(not math.isfinite(s) or s < 0 for s in size) or (
            out[-1].kind in ("sphere", "cylinder") and size[0] <= 0
        ):
            raise URDFError(
                f"{what}: link {link.name!r} has a {out[-1].kind} with invalid size {size}"
            )
    return out


def _read_urdf(data: bytes, source: str, what: str):
    """The URDF parsed by pytorch-kinematics' bundled parser, its joints checked: supported
    types, limits where needed, known links and mimic leaders."""
    from pytorch_kinematics.urdf_parser_py.urdf import URDF

    try:
        with quiet_urdf_parser():
            robot = URDF.from_xml_string(data)
    except Exception as exc:  # the parser raises many types: report them all the same way
        raise URDFError(f"{what}: {source} does not parse as URDF: {exc}") from exc
    if not robot.links:
        raise URDFError(f"{what}: {source} has no <link>")
    links = {link.name for link in robot.links}
    names = {j.name for j in robot.joints}
    for j in robot.joints:
        if j.type not in _JOINT_TYPES:
            raise URDFError(
                f"{what}: joint {j.name!r} in {source} has type {j.type!r}; torchplan models "
                f"{', '.join(sorted(_JOINT_TYPES))} joints"
            )
        if j.type in ("revolute", "prismatic") and (
            j.limit is None or j.limit.lower is None or j.limit.upper is None
        ):
            raise URDFError(f"{what}: {j.type} joint {j.name!r} in {source} has no <limit>")
        if j.parent not in links or j.child not in links:
            raise URDFError(f"{what}: joint {j.name!r} in {source} connects an unknown link")
        if j.mimic is not None and j.mimic.joint not in names:
            raise URDFError(
                f"{what}: joint {j.name!r} in {source} mimics unknown joint {j.mimic.joint!r}"
            )
    return robot


def _build_chain(robot, data: bytes, source: str, what: str):
    """The pytorch-kinematics chain (the FK oracle) of a parsed URDF."""
    import pytorch_kinematics as pk

    if not robot.joints:  # a single rigid link: pytorch-kinematics needs a joint to find the root
        from pytorch_kinematics.frame import Frame, Joint, Link

        root = Frame(robot.links[0].name, link=Link(robot.links[0].name), joint=Joint())
        return pk.Chain(root)
    # The URDF default axis is x; pytorch-kinematics assumes z: write the default out.
    missing_axis = {j.name for j in robot.joints if j.axis is None and j.type != "fixed"}
    try:
        with quiet_urdf_parser():
            return pk.build_chain_from_urdf(_with_axes(data, missing_axis))
    except Exception as exc:
        raise URDFError(f"{what}: pytorch-kinematics cannot build {source}: {exc}") from exc


def _joint_limits(j, kind: str, where: str) -> tuple[float, float]:
    if j.type == "continuous":
        return -math.pi, math.pi
    if kind == "fixed":
        return 0.0, 0.0
    lower, upper = float(j.limit.lower), float(j.limit.upper)
    finite = math.isfinite(lower) and math.isfinite(upper)
    if not finite or lower > upper or max(abs(lower), abs(upper)) > MAX_COORDINATE:
        raise URDFError(f"{where} has limits [{lower}, {upper}]")
    return lower, upper


def _joint_info(j, link, source: str, what: str) -> JointInfo:
    """The :class:`JointInfo` of URDF joint ``j`` into ``link``, values checked."""
    where = f"{what}: joint {j.name!r} in {source}"
    axis = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=np.float64)
    if j.type != "fixed":
        norm = np.linalg.norm(axis)
        if not np.isfinite(norm) or norm == 0:
            raise URDFError(f"{where} has a zero axis")
        axis = axis / norm
    kind = "revolute" if j.type == "continuous" else j.type
    lower, upper = _joint_limits(j, kind, where)
    mimic = None
    if j.mimic is not None and kind != "fixed":
        mult = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
        off = 0.0 if j.mimic.offset is None else float(j.mimic.offset)
        if not (math.isfinite(mult) and math.isfinite(off)):
            raise URDFError(
                f"{where} has a mimic with multiplier {mult} and offset {off}: expected finite "
                "values"
            )
        mimic = (j.mimic.joint, mult, off)
    link_offset = _origin_matrix(
        getattr(link, "origin", None), f"{what}: link {link.name!r} in {source}"
    )
    origin = link_offset @ _origin_matrix(j.origin, where)
    return JointInfo(j.name, kind, axis, origin, lower, upper, j.type == "continuous", mimic)


def parse_urdf(
    path_or_xml: str | os.PathLike,
    *,
    package_dirs: Mapping[str, str | os.PathLike] | None = None,
    mesh_roots: Iterable[str | os.PathLike] | None = None,
    what: str = "Robot.from_urdf",
) -> RobotDescription:
    """Parse a URDF file (or an XML string) into a :class:`RobotDescription`.

    Raises :class:`URDFError` for a missing file, XML that does not parse, a joint type
    torchplan cannot model (floating, planar), a revolute or prismatic joint without limits,
    a mimic of an unknown joint, or links that are not one connected tree. ``mesh_roots``
    confines collision mesh paths (see :func:`resolve_mesh_path`).
    """
    roots = mesh_root_list(mesh_roots, what)
    data, source, base_dir = _read_bytes(path_or_xml)
    refuse_dtd(data, source, what)
    robot = _read_urdf(data, source, what)
    chain = _build_chain(robot, data, source, what)
    links = {link.name: link for link in robot.links}
    link_names = [chain.idx_to_frame[i] for i in range(len(chain.idx_to_frame))]
    if len(link_names) != len(robot.links):
        dropped = sorted(set(links) - set(link_names))
        raise URDFError(
            f"{what}: the links of {source} are not one tree: {', '.join(dropped)} not "
            f"connected to the root {link_names[0]!r}"
        )
    joint_by_child = {j.child: j for j in robot.joints}
    joint_by_name = {j.name: j for j in robot.joints}
    index = {name: i for i, name in enumerate(link_names)}
    parents, joints = [], []
    for name in link_names:
        j = joint_by_child.get(name)
        if j is None:
            parents.append(-1)
            joints.append(JointInfo("", "fixed", np.array([0.0, 0.0, 1.0]), np.eye(4)))
        else:
            parents.append(index[j.parent])
            joints.append(_joint_info(j, links[name], source, what))
    for j in joints:
        if j.mimic is not None:
            leader = joint_by_name[j.mimic[0]]
            if leader.type == "fixed" or leader.mimic is not None:
                raise URDFError(
                    f"{what}: joint {j.name!r} mimics {leader.name!r}, which is fixed or itself "
                    "a mimic; torchplan needs a mimic's leader to be an independent joint"
                )
    collisions = {}
    for name in link_names:
        geoms = _collision_geometry(links[name], base_dir, package_dirs, roots, what)
        if geoms:
            collisions[name] = geoms
    return RobotDescription(
        name=robot.name or "robot",
        source=source,
        chain=chain,
        link_names=link_names,
        parents=parents,
        joints=joints,
        pk_joint_names=list(chain.get_joint_parameter_names()),
        collisions=collisions,
    )


def _circumscribed_icosphere(radius: float, subdivisions: int = 2):
    """An icosphere whose faces lie outside the sphere of ``radius`` (so it contains it)."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    tri = mesh.vertices[mesh.faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    inner = np.abs(np.einsum("fj,fj->f", normals, tri[:, 0])).min()
    mesh.vertices *= radius / inner
    return mesh


def geometry_mesh(geom: Geometry, link_name: str, what: str = "Robot.collision_meshes"):
    """One collision element as a trimesh in the link frame.

    Primitives are meshed so that the mesh contains the exact shape (cylinder and sphere meshes
    are circumscribed), which keeps anything fitted to the mesh conservative for the primitive.
    """
    import trimesh

    if geom.kind == "mesh":
        if geom.path is None and geom.mesh_roots is not None and not geom.tried:
            # nothing outside the roots was looked at, so this says nothing of what is there
            roots = ", ".join(repr(str(r)) for r in geom.mesh_roots)
            raise MeshError(
                f"{what}: collision mesh {geom.filename!r} of link {link_name!r} resolves "
                f"outside the allowed mesh roots ({roots}); refused"
            )
        if geom.path is None:
            raise MeshError(
                f"{what}: collision mesh {geom.filename!r} of link {link_name!r} not found "
                f"(tried {', '.join(geom.tried)}); pass package_dirs= to Robot.from_urdf"
            )
        try:
            loaded = trimesh.load(geom.path, force="mesh", process=False)
        except Exception as exc:
            raise MeshError(
                f"{what}: cannot read collision mesh {str(geom.path)!r} of link {link_name!r}: "
                f"{exc}"
            ) from exc
        if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
            raise MeshError(
                f"{what}: collision mesh {str(geom.path)!r} of link {link_name!r} has no faces"
            )
        mesh = trimesh.Trimesh(
            np.asarray(loaded.vertices, dtype=np.float64) * np.asarray(geom.size),
            np.asarray(loaded.faces),
            process=False,
        )
        mesh.merge_vertices(merge_tex=True, merge_norm=True)
    elif geom.kind == "box":
        mesh = trimesh.creation.box(extents=geom.size)
    elif geom.kind == "cylinder":
        sections = 48
        radius, length = geom.size
        mesh = trimesh.creation.cylinder(
            radius=radius / math.cos(math.pi / sections), height=length, sections=sections
        )
    elif geom.kind == "sphere":
        mesh = _circumscribed_icosphere(geom.size[0])
    else:  # pragma: no cover - parse_urdf only makes the kinds above
        raise AssertionError(geom.kind)
    mesh.apply_transform(geom.origin)
    return mesh


def load_collision_mesh(geoms: list[Geometry], link_name: str, what: str = "Robot"):
    """All of a link's collision elements as one trimesh in the link frame."""
    import trimesh

    meshes = [geometry_mesh(g, link_name, what) for g in geoms]
    mesh = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
    return mesh


def parse_srdf_disabled(path: str | os.PathLike, link_names: list[str]) -> list[tuple[str, str]]:
    """The ``<disable_collisions link1 link2>`` pairs of an SRDF file whose links the robot has.

    Pairs naming a link the URDF lacks are dropped with a warning naming those links (as MoveIt
    does: SRDFs are often shared between variants of a robot). Raises :class:`URDFError` if the
    file is missing or does not parse, or an entry lacks ``link1``/``link2``.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise URDFError(f"Robot.from_urdf(srdf): no such file {str(path)!r}")
    root = parse_xml(path, "Robot.from_urdf(srdf)")
    known = set(link_names)
    pairs, unknown = [], set()
    for el in root.iter("disable_collisions"):
        a, b = el.get("link1"), el.get("link2")
        if not a or not b:
            raise URDFError(
                f"Robot.from_urdf(srdf): {str(path)!r} has a <disable_collisions> without "
                "link1 and link2"
            )
        missing = {name for name in (a, b) if name not in known}
        if missing:
            unknown |= missing
            continue
        pairs.append((a, b))
    if unknown:
        message = (
            f"Robot.from_urdf(srdf): {str(path)!r} disables collisions of link(s) "
            f"{', '.join(sorted(unknown))}, which the URDF does not have; those entries are "
            "ignored"
        )
        warn_user(message)
    return pairs
