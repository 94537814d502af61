"""OMPL.app rigid-body problems: ``.cfg`` problem files, their meshes and ``.path`` solutions.

An OMPL.app problem (``resources/3D/*.cfg``) names a robot mesh and a world mesh and gives the
start and goal poses (position and axis-angle), and the volume the robot's position stays in::

    [problem]
    robot = Apartment_robot.dae
    world = Apartment_env.dae
    start.x = 241.81
    start.theta = 3.124
    start.axis.z = -1.0
    volume.min.x = -73.76
    ...

The frames are OMPL.app's, which reads meshes with assimp:

* Collada node transforms are applied down the scene graph (as trimesh does), then assimp's
  conversion of the file's ``<up_axis>`` to y-up (``Z_UP``: ``(x, y, z) -> (x, z, -y)``;
  ``X_UP``: ``(x, y, z) -> (-y, x, z)``) and its ``<unit meter>`` scale, which trimesh ignore.
  Other formats (STL, OBJ, PLY, OFF) are read as they are.
* The robot's frame is the mean of its vertices as assimp joins them: corners with equal
  position, normal and texture coordinate are one vertex (the face normal stands in where the
  file has none). States give the pose of that frame.

Lengths are the files' units times ``scale`` (OMPL.app's own scenes are not in metres). A
``.path`` file has one state per line, ``x y z qx qy qz qw``.
"""

from __future__ import annotations

import configparser
import math
import re
from pathlib import Path
from typing import cast

import numpy as np
import torch

from torchplan._rotations import matrix_to_euler, quat_xyzw_to_matrix
from torchplan.errors import InputError, ProblemError
from torchplan.scenes._problem import Problem

__all__ = [
    "OMPLAppProblem",
    "load_omplapp",
    "read_omplapp_cfg",
    "read_omplapp_mesh",
    "read_omplapp_path",
]

# assimp's y-up conversion of each Collada up axis (applied after the node transforms)
_UP_AXIS = {
    "Y_UP": np.eye(3),
    "Z_UP": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "X_UP": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}
# grid cells along the world's longest side when no grid_resolution is given
_CELLS_PER_EXTENT = 600


class OMPLAppProblem(dict):
    """The ``[problem]`` section of a ``.cfg`` as read by :func:`read_omplapp_cfg`: ``robot``
    and ``world`` (Paths), ``start`` and ``goal`` ((7,) arrays x, y, z, qx, qy, qz, qw),
    ``volume`` ((2, 3) array or None) and ``name``."""


def _number(section, key: str, path: Path, default: float | None = None) -> float:
    if key not in section:
        if default is not None:
            return default
        raise ProblemError(f"OMPL.app problem {str(path)!r}: [problem] has no {key}")
    try:
        value = float(section[key].split("#")[0].strip())
    except ValueError:
        raise ProblemError(
            f"OMPL.app problem {str(path)!r}: {key} = {section[key]!r} is not a number"
        ) from None
    if not math.isfinite(value):
        raise ProblemError(f"OMPL.app problem {str(path)!r}: {key} = {value} is not finite")
    return value


def _pose(section, prefix: str, path: Path) -> np.ndarray:
    """(7,) x, y, z, qx, qy, qz, qw from ``prefix.x`` ... ``prefix.theta``, ``prefix.axis.*``."""
    xyz = [_number(section, f"{prefix}.{a}", path) for a in "xyz"]
    theta = _number(section, f"{prefix}.theta", path, 0.0)
    axis = np.array([_number(section, f"{prefix}.axis.{a}", path, 0.0) for a in "xyz"])
    norm = float(np.linalg.norm(axis))
    if norm == 0.0:
        if theta != 0.0:
            raise ProblemError(
                f"OMPL.app problem {str(path)!r}: {prefix}.theta = {theta} with a zero axis"
            )
        axis = np.array([1.0, 0.0, 0.0])
    else:
        axis = axis / norm
    quat = [*(axis * math.sin(theta / 2)), math.cos(theta / 2)]
    return np.array([*xyz, *quat])


def read_omplapp_cfg(path: str | Path) -> OMPLAppProblem:
    """Read an OMPL.app ``.cfg`` problem file (its ``[problem]`` section).

    Mesh paths are resolved against the file's folder. Raises :class:`ProblemError` for a
    missing file, section, key or mesh, or a value that is not a number.
    """
    path = Path(path)
    if not path.is_file():
        raise ProblemError(f"OMPL.app problem {str(path)!r}: no such file")
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    try:
        parser.read_string(path.read_text(errors="replace"))
    except configparser.Error as exc:
        raise ProblemError(f"OMPL.app problem {str(path)!r}: not a .cfg file: {exc}") from None
    if "problem" not in parser:
        raise ProblemError(f"OMPL.app problem {str(path)!r}: no [problem] section")
    section = parser["problem"]
    out = OMPLAppProblem(name=section.get("name", path.stem).strip() or path.stem)
    for key in ("robot", "world"):
        if key not in section or not section[key].strip():
            raise ProblemError(f"OMPL.app problem {str(path)!r}: [problem] names no {key} mesh")
        mesh = (path.parent / section[key].strip()).resolve()
        if not mesh.is_file():
            raise ProblemError(
                f"OMPL.app problem {str(path)!r}: its {key} mesh {str(mesh)!r} is missing"
            )
        out[key] = mesh
    out["start"] = _pose(section, "start", path)
    out["goal"] = _pose(section, "goal", path)
    keys = [f"volume.{e}.{a}" for e in ("min", "max") for a in "xyz"]
    if all(k in section for k in keys):
        volume = np.array([_number(section, k, path) for k in keys]).reshape(2, 3)
        if (volume[0] > volume[1]).any():
            raise ProblemError(f"OMPL.app problem {str(path)!r}: volume.min exceeds volume.max")
        out["volume"] = volume
    else:
        out["volume"] = None
    return out


def _collada_frame(path: Path) -> np.ndarray:
    """assimp's 3x3 conversion of a Collada file (up axis, unit scale)."""
    head = path.read_bytes()[:20_000].decode("utf-8", errors="replace")
    asset = re.search(r"<asset>(.*?)</asset>", head, re.S)
    text = asset.group(1) if asset else ""
    up = re.search(r"<up_axis>\s*([XYZ]_UP)\s*</up_axis>", text)
    unit = re.search(r"<unit\b[^>]*\bmeter\s*=\s*\"([^\"]+)\"", text)
    scale = float(unit.group(1)) if unit else 1.0
    if not math.isfinite(scale) or scale <= 0:
        scale = 1.0
    return scale * _UP_AXIS[up.group(1) if up else "Y_UP"]


def _file_has_normals(path: Path) -> bool:
    """Whether a mesh file stores vertex normals (Collada, OBJ and ASCII PLY can)."""
    suffix = path.suffix.lower()
    marker = {".dae": b'semantic="NORMAL"', ".obj": b"\nvn ", ".ply": b"property float nx"}
    if suffix not in marker:
        return False
    return marker[suffix] in path.read_bytes()[: 1 << 26]


def _read_parts(path: Path):
    """(vertices, faces, corner normals or None, corner uvs or None) per placed geometry, in
    OMPL.app's frame, with vertices as the file stores them (not merged)."""
    import trimesh

    try:
        # force="scene" always gives a Scene; trimesh annotates the base Geometry
        scene = cast("trimesh.Scene", trimesh.load(str(path), force="scene", process=False))
    except Exception as exc:  # trimesh raises many kinds for unreadable files
        raise ProblemError(f"OMPL.app mesh {str(path)!r}: cannot read it: {exc}") from exc
    frame = _collada_frame(path) if path.suffix.lower() == ".dae" else np.eye(3)
    has_normals = _file_has_normals(path)
    parts = []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geom = scene.geometry[name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        rot = frame @ transform[:3, :3]
        verts = np.asarray(geom.vertices, float) @ rot.T + frame @ transform[:3, 3]
        normals = None
        if has_normals:
            normals = np.asarray(geom.vertex_normals, float) @ rot.T
        uv = getattr(geom.visual, "uv", None)
        uv = None if uv is None or len(uv) != len(verts) else np.asarray(uv, float)
        parts.append((verts, np.asarray(geom.faces, np.int64), normals, uv))
    if not parts:
        raise ProblemError(f"OMPL.app mesh {str(path)!r}: no triangles")
    return parts


def _joined_mean(parts) -> np.ndarray:
    """Mean of the vertices as assimp joins them (equal position, normal and texture
    coordinate per placed mesh; the face normal where there is no vertex normal)."""
    total, count = np.zeros(3), 0
    for verts, faces, normals, uv in parts:
        corners = faces.reshape(-1)
        pos = verts[corners]
        tri = verts[faces]
        face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        face_n /= np.maximum(np.linalg.norm(face_n, axis=1, keepdims=True), 1e-300)
        nrm = normals[corners] if normals is not None else np.repeat(face_n, 3, axis=0)
        cols = [pos, nrm] + ([uv[corners]] if uv is not None else [])
        key = np.concatenate(cols, 1).astype(np.float32)
        _, first = np.unique(key, axis=0, return_index=True)
        total += pos[first].sum(0)
        count += len(first)
    return total / count


def read_omplapp_mesh(path: str | Path, *, centre: bool = False, scale: float = 1.0):
    """One mesh file as one ``trimesh.Trimesh`` in OMPL.app's frame (see the module docstring),
    lengths times ``scale``; with ``centre``, moved so that OMPL.app's robot frame (the joined
    vertex mean) is the origin. Returns ``(mesh, offset (3,))``: the mesh and the point of the
    file (in OMPL.app's frame, times ``scale``) that became the origin (zeros without
    ``centre``)."""
    import trimesh

    path = Path(path)
    parts = _read_parts(path)
    offset = _joined_mean(parts) if centre else np.zeros(3)
    verts, faces, base = [], [], 0
    for v, f, _, _ in parts:
        verts.append(v - offset)
        faces.append(f + base)
        base += len(v)
    mesh = trimesh.Trimesh(np.concatenate(verts) * scale, np.concatenate(faces), process=True)
    return mesh, offset * scale


def _states_to_q(states: np.ndarray, scale: float) -> torch.Tensor:
    """(L, 7) x, y, z, qx, qy, qz, qw -> (L, 6) free-flyer configurations (float64)."""
    s = torch.as_tensor(states, dtype=torch.float64)
    quat = s[:, 3:7]
    norm = quat.norm(dim=1, keepdim=True)
    if bool((norm < 1e-9).any()):
        raise InputError("OMPL.app state: a quaternion is zero")
    euler = matrix_to_euler(quat_xyzw_to_matrix(quat / norm))
    return torch.cat([s[:, :3] * scale, euler], 1)


def read_omplapp_path(
    path: str | Path,
    *,
    scale: float = 1.0,
    as_config: bool = True,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Read an OMPL.app ``.path`` (SE(3) states, one per line: ``x y z qx qy qz qw``).

    Returns (L, 6) free-flyer configurations ``(x, y, z, yaw, pitch, roll)`` (positions times
    ``scale``), or with ``as_config=False`` the (L, 7) states as written. Raises
    :class:`ProblemError` for a missing file or a malformed line.
    """
    path = Path(path)
    if not path.is_file():
        raise ProblemError(f"OMPL.app path {str(path)!r}: no such file")
    rows = []
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        fields = line.split("#")[0].split()
        if not fields:
            continue
        try:
            values = [float(v) for v in fields]
        except ValueError:
            values = []
        if len(values) != 7 or not all(math.isfinite(v) for v in values):
            raise ProblemError(
                f"OMPL.app path {str(path)!r}, line {number}: expected 7 numbers "
                f"(x y z qx qy qz qw), got {line.strip()!r:.80}"
            )
        rows.append(values)
    if not rows:
        raise ProblemError(f"OMPL.app path {str(path)!r}: no states")
    states = np.asarray(rows)
    dtype = dtype or torch.get_default_dtype()
    if not as_config:
        out = torch.as_tensor(states, dtype=torch.float64)
        out[:, :3] *= scale
        return out.to(device=device, dtype=dtype)
    return _states_to_q(states, scale).to(device=device, dtype=dtype)


def load_omplapp(
    cfg: str | Path,
    *,
    scale: float = 1.0,
    robot_spheres=None,
    fit_config=None,
    grid_resolution: float | None = None,
    mesh_mode: str = "auto",
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Problem:
    """An OMPL.app ``.cfg`` problem as a free-flyer :class:`Problem` (see the module docstring).

    Args:
        cfg: the ``.cfg`` file; its robot and world meshes are read from its folder.
        scale: metres per file unit (e.g. 0.0254 for inches); every length is multiplied.
        robot_spheres: (S, 4) spheres (x, y, z, r) in the robot frame (metres after scaling);
            default: fitted to the robot mesh by ``tp.Robot.free_flyer`` with ``fit_config``.
        grid_resolution: the world's distance grid spacing (metres after scaling); default:
            the world's longest side / 600.
        mesh_mode: ``World(mesh_mode=...)``: ``"auto"``, ``"grid"`` or ``"exact"``.

    The problem's ``info`` holds ``body_mesh`` (the robot mesh in its frame), ``world_mesh``,
    ``cfg``, ``scale`` and ``robot_offset`` (the robot frame's origin in the robot file).
    """
    from torchplan.robot import Robot
    from torchplan.world import World

    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not scale > 0:
        raise InputError(f"load_omplapp(scale): expected a number > 0, got {scale!r}")
    scale = float(scale)
    spec = read_omplapp_cfg(cfg)
    body, offset = read_omplapp_mesh(spec["robot"], centre=True, scale=scale)
    world_mesh, _ = read_omplapp_mesh(spec["world"], scale=scale)
    if spec["volume"] is not None:
        bounds = spec["volume"] * scale
    else:  # OMPL.app infers the volume from the world's extent
        bounds = np.asarray(world_mesh.bounds, float)
    extent = float(np.ptp(world_mesh.bounds, axis=0).max())
    resolution = grid_resolution or extent / _CELLS_PER_EXTENT
    dtype = dtype or torch.get_default_dtype()
    device = torch.device(device) if device is not None else torch.device("cpu")
    name = spec["name"]
    shape = robot_spheres if robot_spheres is not None else body
    kwargs = {} if robot_spheres is not None else {"fit_config": fit_config}
    robot = Robot.free_flyer(shape, bounds, name=name, **kwargs).to(device=device, dtype=dtype)
    world = World(
        meshes=[world_mesh],
        grid_resolution=resolution,
        mesh_mode=mesh_mode,
        dtype=dtype,
        device=device,
    )
    queries = _states_to_q(np.stack([spec["start"], spec["goal"]]), scale)
    start, goal = queries.to(device=device, dtype=dtype).unbind(0)
    return Problem(
        name=name,
        start=start,
        goal=goal,
        robot=robot,
        world=world,
        description=f"OMPL.app problem {Path(cfg).name}: {spec['robot'].name} in "
        f"{spec['world'].name}",
        info={
            "cfg": str(cfg),
            "body_mesh": body,
            "world_mesh": world_mesh,
            "scale": scale,
            "robot_offset": offset,
        },
    )
