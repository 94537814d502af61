"""How far each sphere can be from the axes of the joints that move it (lever arms).

Along a straight joint-space motion a sphere centre moves at most ``Σ_j |Δq_j| C_js``, where
``C_js`` bounds the centre's distance from joint j's axis over every configuration of the joints
between them (1 per metre for a prismatic joint). Going up the kinematic tree from the sphere's
link, a ball holds every position the centre can take in the current link's frame: a revolute
joint below turns the ball's centre onto its axis and widens the ball by the distance it had
from it, a prismatic joint shifts it to the middle of its travel and widens it by half the
travel, a frozen joint moves it rigidly. The ball's distance to a joint's axis bounds ``C``.
All in float64 on the host: computed once per robot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from torchplan.robot._kinematics import LinkDrive
from torchplan.robot._urdf import RobotDescription

__all__ = ["SphereLeverArms", "sphere_lever_arms"]


class SphereLeverArms(NamedTuple):
    """Per-sphere lever arms of a robot (S spheres, L links).

    Attributes:
        contrib: (S, L) float64: ``|mult_k| U[s, k]``, where ``U[s, k]`` bounds sphere s's
            centre's distance (m) from the axis of link k's joint (1 for prismatic) and
            ``mult_k`` is the joint's multiplier of its driving dof (mimic joints); 0 where
            link k's joint does not move sphere s.
        link_dof: (L,) int64: the dof that drives each link's joint, -1 where none does.
        moving: (S,) the links whose joints move each sphere.
    """

    contrib: np.ndarray
    link_dof: np.ndarray
    moving: tuple[frozenset[int], ...]


def _ancestry(parents: Sequence[int], link: int) -> list[int]:
    """Links from ``link`` up to the root, ``link`` first."""
    out = []
    while link >= 0:
        out.append(link)
        link = parents[link]
    return out


def _frozen(kind: str, axis: np.ndarray, value: float, f: np.ndarray) -> np.ndarray:
    """Point ``f`` moved by a joint frozen at ``value`` (a shift or an axis-angle turn)."""
    if kind == "prismatic":
        return f + value * axis
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rot = np.eye(3) + math.sin(value) * k + (1 - math.cos(value)) * (k @ k)
    return rot @ f


def sphere_lever_arms(
    desc: RobotDescription,
    drives: Sequence[LinkDrive],
    lower: np.ndarray,
    upper: np.ndarray,
    spheres_local: np.ndarray,
    sphere_links: np.ndarray,
) -> SphereLeverArms:
    """The :class:`SphereLeverArms` of spheres ``spheres_local`` (S, 4) fixed in links
    ``sphere_links`` (S,), for joints driven by ``drives`` within ``lower``/``upper`` (dof,)."""
    parents = list(desc.parents)
    local = np.asarray(spheres_local, dtype=np.float64)
    sphere_links = np.asarray(sphere_links)
    n_links = len(parents)
    contrib = np.zeros((local.shape[0], n_links))
    link_dof = np.array([d.dof for d in drives])
    moving: list[frozenset[int]] = []
    for s in range(local.shape[0]):  # setup only: once per sphere
        f = local[s, :3].copy()  # centre of the ball of possible positions, in link k's frame
        rho = 0.0
        mine = set()
        for k in _ancestry(parents, int(sphere_links[s])):
            if parents[k] < 0:
                break
            joint, drive = desc.joints[k], drives[k]
            axis = np.asarray(joint.axis, dtype=np.float64)
            axis = axis / max(np.linalg.norm(axis), 1e-300)
            if drive.dof >= 0 and drive.kind == "revolute":
                along = float(f @ axis)
                off_axis = float(np.linalg.norm(f - along * axis))
                contrib[s, k] = abs(drive.mult) * (off_axis + rho)
                f, rho = along * axis, rho + off_axis
                mine.add(k)
            elif drive.dof >= 0 and drive.kind == "prismatic":
                contrib[s, k] = abs(drive.mult)
                lo = drive.mult * lower[drive.dof] + drive.offset
                hi = drive.mult * upper[drive.dof] + drive.offset
                f = f + 0.5 * (lo + hi) * axis
                rho += 0.5 * abs(hi - lo)
                mine.add(k)
            elif drive.kind in ("revolute", "prismatic"):  # frozen at its offset
                f = _frozen(drive.kind, axis, drive.offset, f)
            origin = np.asarray(joint.origin, dtype=np.float64)
            f = origin[:3, :3] @ f + origin[:3, 3]
        moving.append(frozenset(mine))
    return SphereLeverArms(contrib, link_dof, tuple(moving))
