"""Roadmap files: what ``PRM.save`` writes, what ``PRM.load`` accepts, and fingerprints.

A roadmap file is a ``torch.save`` of a dict (read back with ``weights_only=True``: tensors and
plain values only)::

    format: "torchplan.PRM"   version: FORMAT_VERSION (files of version 1 are read too)
    config: PRMConfig.to_dict()          space: ConfigSpace.state_dict() (kind, bounds, ...)
    roadmap: milestones, member, edges, cost, state, proven, suspect, witnesses, counters
    fingerprint: {"kind": "checker", "digest": sha256 hex} or {"kind": "function", "digest": None}

A file is data, not a proof. :func:`check_file` validates its structure (keys, types, shapes,
dtypes, index ranges, finiteness) and names the fault in an :class:`InputError`. The planner
then treats what the file says about validity as a claim to confirm: milestones are checked
again when loaded, and an edge the file marks valid is checked again (or certified) the first
time a path uses it, before that path is returned as solved. A tampered or mismatched file can
therefore cost time but never yield a path through an obstacle.

The fingerprint of a ``tp.CollisionChecker`` hashes what decides validity: the robot's joint
limits, its spheres at fixed probe configurations (kinematics and sphere model together), its
self-collision pairs, the world's primitive rows, meshes and distance field, and the margin. A
plain validity function has none. When the file's fingerprint differs from the checker's, the
file's blocked-edge marks and witnesses are dropped too (they describe another world).
"""

from __future__ import annotations

import hashlib
import math
import os
from typing import Any

import numpy as np
import torch

from torchplan.errors import InputError, describe
from torchplan.planners.sampling import hash_uniform

__all__ = ["FORMAT", "FORMAT_VERSION", "check_file", "fingerprint", "read_file"]

FORMAT = "torchplan.PRM"
FORMAT_VERSION = 2
_QUANTUM = 1e-6  # metres: values are rounded to this before hashing (float noise across devices)
_PROBES = 16  # probe configurations of a robot's fingerprint
_ROADMAP_KEYS = (
    "samples_drawn",
    "rounds",
    "milestones",
    "member",
    "edges",
    "state",
    "suspect",
    "witnesses",
)


def read_file(path: Any, map_location=None) -> dict:
    """``torch.load(path, weights_only=True)``; every failure is an InputError naming the file."""
    label = f"PRM.load({os.fspath(path)!s})" if isinstance(path, (str, os.PathLike)) else "PRM.load"
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError as exc:
        raise InputError(f"{label}: no such file") from exc
    except IsADirectoryError as exc:
        raise InputError(f"{label}: a directory, not a roadmap file") from exc
    except EOFError as exc:
        raise InputError(f"{label}: the file is empty or truncated") from exc
    except Exception as exc:  # torch, zipfile and unpickling errors of a corrupt file
        text = str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
        raise InputError(f"{label}: not a readable roadmap file ({text})") from exc
    return state


def _fault(name: str, text: str) -> InputError:
    return InputError(f"{name}: {text}")


def _int(value: object, name: str, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 1 << 53:
        raise _fault(name, f"{key} must be an int in [0, 2**53), got {value!r}")
    return value


def _tensor(roadmap: dict, key: str, name: str, rank: int, kind: str) -> torch.Tensor:
    """roadmap[key] as a tensor of the given rank and kind ('float', 'int8', 'int64', 'bool')."""
    t = roadmap[key]
    if not isinstance(t, torch.Tensor) or t.dim() != rank:
        raise _fault(name, f"roadmap {key} must be a {rank}-D tensor, got {describe(t)}")
    ok = {
        "float": t.is_floating_point(),
        "int8": t.dtype == torch.int8,
        "int64": t.dtype == torch.int64,
        "bool": t.dtype == torch.bool,
    }[kind]
    if not ok:
        expected = "floating" if kind == "float" else kind
        raise _fault(name, f"roadmap {key} must be a {expected} tensor, got {describe(t)}")
    return t


def _bits(t: torch.Tensor, key: str, name: str, high: int) -> None:
    if t.numel() and (int(t.min()) < 0 or int(t.max()) > high):
        raise _fault(name, f"roadmap {key} values must lie in [0, {high}]")


def check_file(state: object, name: str) -> int:
    """Validate a loaded roadmap state's structure (not its claims); returns its version.

    Raises an InputError that names ``name`` (the file or the call) and the first fault.
    """
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise _fault(name, "not a roadmap saved by PRM.save / PRM.state_dict")
    version = state.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise _fault(name, f"bad format version {version!r}")
    if version > FORMAT_VERSION:
        raise _fault(
            name, f"format version {version} is newer than this torchplan reads ({FORMAT_VERSION})"
        )
    for key in ("config", "space", "roadmap"):
        if not isinstance(state.get(key), dict):
            raise _fault(name, f"{key} must be a dict, got {describe(state.get(key))}")
    if version >= 2:
        fp = state.get("fingerprint")
        if (
            not isinstance(fp, dict)
            or fp.get("kind") not in ("checker", "function")
            or not (fp.get("digest") is None or isinstance(fp.get("digest"), str))
        ):
            raise _fault(name, f"fingerprint must be a dict of kind and digest, got {fp!r}")
    return version


def check_roadmap(roadmap: dict, dof: int, name: str) -> None:
    """Validate the roadmap tensors of a state: keys, ranks, dtypes, sizes, index ranges and
    finiteness (one host sync per check; files are read rarely)."""
    missing = [k for k in _ROADMAP_KEYS if k not in roadmap]
    if missing:
        raise _fault(name, f"the roadmap lacks {missing}")
    for key in ("samples_drawn", "rounds"):
        _int(roadmap[key], name, key)
    if "focus_drawn" in roadmap:
        _int(roadmap["focus_drawn"], name, "focus_drawn")
    m = _tensor(roadmap, "milestones", name, 2, "float")
    w = _tensor(roadmap, "witnesses", name, 2, "float")
    for key, t in (("milestones", m), ("witnesses", w)):
        if t.shape[1] != dof:
            raise _fault(
                name, f"roadmap {key} must have {dof} columns (the space's dof), got {describe(t)}"
            )
        if t.numel() and not bool(torch.isfinite(t).all()):
            raise _fault(name, f"roadmap {key} hold NaN or inf")
    n = m.shape[0]
    member = _tensor(roadmap, "member", name, 2, "bool")
    if tuple(member.shape) != (1, n):
        raise _fault(name, f"roadmap member must have shape (1, {n}), got {describe(member)}")
    edges = _tensor(roadmap, "edges", name, 2, "int64")
    if edges.shape[0] != 3:
        raise _fault(name, f"roadmap edges must have shape (3, E), got {describe(edges)}")
    e = edges.shape[1]
    for key in ("state", "proven", "suspect"):
        if key not in roadmap:  # files written before certification have no proven marks
            continue
        t = _tensor(roadmap, key, name, 1, "int8")
        if t.shape[0] != e:
            raise _fault(
                name, f"roadmap {key} must have shape ({e},) like edges, got {describe(t)}"
            )
    _bits(roadmap["state"], "state", name, 2)
    if "proven" in roadmap:
        _bits(roadmap["proven"], "proven", name, 7)
    _bits(roadmap["suspect"], "suspect", name, 3)
    if "cost" in roadmap:
        cost = _tensor(roadmap, "cost", name, 1, "float")
        if cost.shape[0] != e:
            raise _fault(
                name, f"roadmap cost must have shape ({e},) like edges, got {describe(cost)}"
            )
    if e:
        ep, eu, ev = edges.unbind(0)
        if bool((ep != 0).any()):
            raise _fault(name, "roadmap edges must all belong to problem 0")
        if int(eu.min()) < 0 or int(ev.max()) >= n or not bool((eu < ev).all()):
            raise _fault(name, f"roadmap edges must join milestones u < v in [0, {n})")
        if torch.unique(eu * n + ev).shape[0] != e:
            raise _fault(name, "roadmap edges hold duplicates")


# --- fingerprints ----------------------------------------------------------------------------


def _feed(h, label: str, value) -> None:
    """Hash a label and a value: tensors and arrays rounded to the quantum, then as int64."""
    h.update(label.encode())
    if isinstance(value, torch.Tensor):
        value = value.detach().to("cpu").numpy()
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            v = np.asarray(value, dtype=np.float64)
            q = np.where(np.isfinite(v), np.round(v / _QUANTUM), 0.0)
            h.update(np.asarray(q, dtype=np.int64).tobytes())
            h.update(np.isfinite(v).tobytes())
        else:
            h.update(np.asarray(value, dtype=np.int64).tobytes())
        h.update(str(value.shape).encode())
        return
    h.update(repr(value).encode())


def _robot_probes(robot) -> torch.Tensor:
    lower = robot.lower.detach().to("cpu", torch.float64)
    upper = robot.upper.detach().to("cpu", torch.float64)
    cont = robot.continuous.detach().to("cpu", torch.bool)
    lower = torch.where(cont, torch.full_like(lower, -math.pi), lower)
    upper = torch.where(cont, torch.full_like(upper, math.pi), upper)
    u = hash_uniform(0x5EED, torch.arange(_PROBES), lower.shape[0], dtype=torch.float64)
    return lower + u * (upper - lower)


def _checker_digest(checker) -> str | None:
    """The sha256 of what decides a checker's validity (see the module docstring), or None
    for an object that does not expose it."""
    robot, world = checker.robot, checker.world
    needed = ("lower", "upper", "continuous", "spheres")
    if not all(hasattr(robot, a) for a in needed) or not hasattr(world, "cuboids"):
        return None
    h = hashlib.sha256()
    _feed(h, "margin", np.asarray([float(checker.margin)]))
    _feed(h, "self_collision", bool(getattr(checker, "self_collision", True)))
    _feed(h, "lower", robot.lower)
    _feed(h, "upper", robot.upper)
    _feed(h, "continuous", robot.continuous)
    probes = _robot_probes(robot)
    with torch.no_grad():
        try:  # float64 on the CPU: the same numbers whatever the robot's device
            spheres = robot.to(device="cpu", dtype=torch.float64).spheres(probes)
        except (AttributeError, TypeError):
            spheres = robot.spheres(probes.to(robot.lower))
    _feed(h, "spheres", spheres)
    pairs = getattr(robot, "self_collision_pairs", None)
    if pairs is not None:
        _feed(h, "pairs", torch.as_tensor(pairs))
    for kind in ("cuboids", "cylinders", "capsules", "spheres"):
        _feed(h, f"world.{kind}", getattr(world, kind))
    counts = getattr(world, "counts", {})
    for kind in sorted(counts):
        _feed(h, f"world.count.{kind}", counts[kind])
    for i, meshes in enumerate(getattr(world, "meshes", [])):
        for j, mesh in enumerate(meshes):
            _feed(h, f"mesh.{i}.{j}.vertices", np.asarray(mesh.vertices))
            _feed(h, f"mesh.{i}.{j}.faces", np.asarray(mesh.faces))
    if getattr(world, "has_field", False):  # meshes and point clouds baked into a grid
        box = world.bounds()  # (P, 2, 3)
        u = hash_uniform(0xF1E1D, torch.arange(256, device=box.device), 3, dtype=box.dtype)
        points = box[:, None, 0] + u[None] * (box[:, None, 1] - box[:, None, 0])
        points = points if world.batch_size is not None else points[0]
        with torch.no_grad():
            _feed(h, "field", torch.round(world.distance(points) * 1e4))
    return h.hexdigest()


def fingerprint(checker_or_validity) -> dict:
    """``{"kind": "checker", "digest": hex}`` for a ``tp.CollisionChecker`` (or its bound
    ``is_valid``), ``{"kind": "function", "digest": None}`` for anything else."""
    obj = checker_or_validity
    owner = getattr(obj, "__self__", None)
    if owner is not None and getattr(obj, "__name__", "") == "is_valid":
        obj = owner
    if all(hasattr(obj, a) for a in ("robot", "world", "margin", "is_valid")):
        digest = _checker_digest(obj)
        if digest is not None:
            return {"kind": "checker", "digest": digest}
    return {"kind": "function", "digest": None}
