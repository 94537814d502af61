"""Readers for MoveIt's YAML messages: PlanningScene (obstacles) and MotionPlanRequest (queries).

MotionBenchMaker ships its problems in these two formats (``sceneNNNN.yaml``,
``requestNNNN.yaml``). Only what collision checking and planning need is read: the collision
objects' primitives and meshes with their poses, and the start and joint-goal states.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from torchplan.errors import SceneError

__all__ = [
    "MotionPlanRequest",
    "SceneError",
    "read_motion_plan_request",
    "read_planning_scene",
]

# shape_msgs/SolidPrimitive type constants, for files that store numbers instead of names
_PRIMITIVE_TYPES = {1: "box", 2: "sphere", 3: "cylinder", 4: "cone"}


def _load_yaml(path: Any, what: str) -> dict:
    import yaml

    try:
        path = Path(path)
    except TypeError as exc:
        raise SceneError(f"{what}: expected a file path, got {path!r}") from exc
    if not path.is_file():
        raise SceneError(f"{what}: no such file: {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise SceneError(f"{what}: {path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise SceneError(f"{what}: {path} holds {type(data).__name__}, expected a mapping")
    return data


def _vector(value: Any, keys: str, where: str) -> np.ndarray:
    """A vector given as a list ``[x, y, z]`` or a mapping ``{x: .., y: .., z: ..}``."""
    if isinstance(value, dict):
        try:
            value = [value[k] for k in keys]
        except KeyError as exc:
            raise SceneError(f"{where}: missing key {exc.args[0]!r}") from exc
    try:
        out = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise SceneError(f"{where}: expected {len(keys)} numbers, got {value!r}") from exc
    if out.shape != (len(keys),) or not np.isfinite(out).all():
        raise SceneError(f"{where}: expected {len(keys)} finite numbers, got {value!r}")
    return out


def _pose(value: Any, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), quaternion (4,) as x, y, z, w normalised) of a geometry_msgs/Pose."""
    if value is None:
        return np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
    if not isinstance(value, dict):
        raise SceneError(f"{where}: expected a pose mapping with position and orientation")
    pos = _vector(value.get("position", [0, 0, 0]), "xyz", f"{where}.position")
    quat = _vector(value.get("orientation", [0, 0, 0, 1]), "xyzw", f"{where}.orientation")
    norm = np.linalg.norm(quat)
    if norm < 1e-9:
        raise SceneError(f"{where}.orientation: the quaternion is zero")
    return pos, quat / norm


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _compose(parent, child):
    """Pose of ``child`` (given in ``parent``'s frame) in the world."""
    (pp, pq), (cp, cq) = parent, child
    return pp + _quat_matrix(pq) @ cp, _quat_mul(pq, cq)


def _mesh(msg: Any, where: str):
    import trimesh

    if not isinstance(msg, dict) or "vertices" not in msg or "triangles" not in msg:
        raise SceneError(f"{where}: expected a shape_msgs/Mesh with vertices and triangles")
    verts = np.stack([_vector(v, "xyz", f"{where}.vertices") for v in msg["vertices"]])
    faces = []
    for t in msg["triangles"]:
        idx = t.get("vertex_indices") if isinstance(t, dict) else t
        try:
            faces.append([int(i) for i in idx])
        except (TypeError, ValueError) as exc:
            raise SceneError(f"{where}.triangles: expected 3 vertex indices, got {t!r}") from exc
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= len(verts):
        raise SceneError(f"{where}.triangles: expected triples of valid vertex indices")
    return trimesh.Trimesh(verts, faces, process=False)


def read_planning_scene(path: Any) -> dict[str, Any]:
    """Parse a MoveIt PlanningScene YAML into :class:`~torchplan.world.World` keyword arguments.

    Returns ``{"cuboids": (K, 10), "cylinders": (K, 9), "spheres": (K, 4)}`` as float64 numpy
    arrays and ``"meshes": [(trimesh.Trimesh, pose (4, 4)), ...]``. Primitive poses are composed
    with the object's ``pose`` when the file gives one. Raises :class:`SceneError`.
    """
    data = _load_yaml(path, "World.from_moveit_scene")
    world = data.get("world", data)
    if not isinstance(world, dict):
        raise SceneError(f"World.from_moveit_scene: {path}: 'world' is not a mapping")
    objects = world.get("collision_objects") or []
    if not isinstance(objects, list):
        raise SceneError(f"World.from_moveit_scene: {path}: collision_objects is not a list")
    boxes, cylinders, spheres, meshes = [], [], [], []
    for i, obj in enumerate(objects):
        where = f"{Path(path).name}: collision_objects[{i}]"
        if not isinstance(obj, dict):
            raise SceneError(f"{where}: expected a mapping")
        where += f" ({obj.get('id', '?')})"
        if obj.get("planes"):
            raise SceneError(f"{where}: planes are not supported (use a large thin box)")
        frame = _pose(obj.get("pose"), f"{where}.pose")
        prims = obj.get("primitives") or []
        poses = obj.get("primitive_poses") or []
        if not isinstance(prims, list) or not isinstance(poses, list) or len(prims) != len(poses):
            raise SceneError(
                f"{where}: expected as many primitive_poses as primitives, "
                f"got {len(poses) if isinstance(poses, list) else poses!r} for "
                f"{len(prims) if isinstance(prims, list) else prims!r}"
            )
        for j, (prim, pose) in enumerate(zip(prims, poses)):
            pw = f"{where}.primitives[{j}]"
            if not isinstance(prim, dict):
                raise SceneError(f"{pw}: expected a mapping with type and dimensions")
            kind = prim.get("type")
            kind = _PRIMITIVE_TYPES.get(kind, kind) if isinstance(kind, int) else kind
            dims = prim.get("dimensions")
            pos, quat = _compose(frame, _pose(pose, f"{where}.primitive_poses[{j}]"))
            expected = {"box": 3, "cylinder": 2, "sphere": 1}.get(str(kind).lower())
            if expected is None:
                raise SceneError(
                    f"{pw}: unsupported primitive type {kind!r} (box, cylinder, sphere)"
                )
            dims = _vector(dims, "xyz"[:expected] if expected != 2 else "hr", f"{pw}.dimensions")
            if (dims < 0).any():
                raise SceneError(f"{pw}.dimensions: expected sizes >= 0, got {dims.tolist()}")
            kind = str(kind).lower()
            if kind == "box":
                boxes.append([*pos, *quat, *dims])
            elif kind == "cylinder":
                cylinders.append([*pos, *quat, *dims])  # MoveIt order: height, radius
            else:
                spheres.append([*pos, dims[0]])
        mesh_msgs = obj.get("meshes") or []
        mesh_poses = obj.get("mesh_poses") or []
        if len(mesh_msgs) != len(mesh_poses):
            raise SceneError(f"{where}: expected as many mesh_poses as meshes")
        for j, (msg, pose) in enumerate(zip(mesh_msgs, mesh_poses)):
            pos, quat = _compose(frame, _pose(pose, f"{where}.mesh_poses[{j}]"))
            matrix = np.eye(4)
            matrix[:3, :3], matrix[:3, 3] = _quat_matrix(quat), pos
            meshes.append((_mesh(msg, f"{where}.meshes[{j}]"), matrix))

    def table(rows: list, width: int) -> np.ndarray:
        return np.asarray(rows, dtype=np.float64).reshape(-1, width)

    return {
        "cuboids": table(boxes, 10),
        "cylinders": table(cylinders, 9),
        "spheres": table(spheres, 4),
        "meshes": meshes,
    }


class MotionPlanRequest(NamedTuple):
    """The start state and joint goal of a MoveIt MotionPlanRequest.

    Attributes:
        start: joint name -> position (rad or m) of ``start_state.joint_state``.
        goal: joint name -> position of ``goal_constraints[0].joint_constraints``.
        group_name: the planning group, e.g. ``"panda_arm"`` ("" when absent).
    """

    start: dict[str, float]
    goal: dict[str, float]
    group_name: str

    def start_for(self, joint_names: list[str]) -> list[float]:
        """Start positions in the order of ``joint_names`` (e.g. ``robot.joint_names``)."""
        return self._ordered(self.start, joint_names, "start_state")

    def goal_for(self, joint_names: list[str]) -> list[float]:
        """Goal positions in the order of ``joint_names``."""
        return self._ordered(self.goal, joint_names, "goal_constraints[0]")

    @staticmethod
    def _ordered(values: dict[str, float], names: list[str], what: str) -> list[float]:
        missing = [n for n in names if n not in values]
        if missing:
            raise SceneError(
                f"MotionPlanRequest.{what}: no value for joints {missing}; "
                f"the file names {sorted(values)}"
            )
        return [values[n] for n in names]


def read_motion_plan_request(path: Any) -> MotionPlanRequest:
    """Parse a MoveIt MotionPlanRequest YAML (MotionBenchMaker's ``requestNNNN.yaml``).

    Reads ``start_state.joint_state`` (name, position) and the first goal's joint constraints.
    Raises :class:`SceneError` when either is missing or malformed.
    """
    data = _load_yaml(path, "read_motion_plan_request")
    name = Path(path).name
    try:
        js = data["start_state"]["joint_state"]
        names, positions = list(js["name"]), [float(v) for v in js["position"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise SceneError(f"{name}: start_state.joint_state needs name and position lists") from exc
    if len(names) != len(positions):
        raise SceneError(f"{name}: start_state has {len(names)} names, {len(positions)} positions")
    try:
        constraints = data["goal_constraints"][0]["joint_constraints"]
        goal = {str(c["joint_name"]): float(c["position"]) for c in constraints}
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise SceneError(f"{name}: goal_constraints[0].joint_constraints is missing") from exc
    start = dict(zip(map(str, names), positions))
    for label, values in (("start_state", start), ("goal_constraints[0]", goal)):
        if not all(math.isfinite(v) for v in values.values()):
            raise SceneError(f"{name}: {label} holds non-finite positions")
    return MotionPlanRequest(start, goal, str(data.get("group_name", "")))
