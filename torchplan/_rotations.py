"""Rotations, batched: quaternions in either storage order, yaw-pitch-roll Euler angles, matrices.

Function names say the quaternion order: ``xyzw`` is MoveIt's and ROS's (scene files),
``wxyz`` the free flyer's internal one. Euler angles are (yaw, pitch, roll) with
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``, the free flyer's joint order. Matrices have the rotated
local axes as columns, so ``R @ p_local + t`` maps local points to the parent frame.
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "euler_to_matrix",
    "euler_to_quaternion",
    "matrix_to_euler",
    "quat_wxyz_angle",
    "quat_wxyz_multiply",
    "quat_wxyz_slerp",
    "quat_wxyz_to_matrix",
    "quat_xyzw_to_matrix",
    "wrap_angle",
]

_TWO_PI = 2.0 * math.pi


def wrap_angle(x: torch.Tensor) -> torch.Tensor:
    """Angles wrapped into [-π, π)."""
    return torch.remainder(x + math.pi, _TWO_PI) - math.pi


def quat_xyzw_to_matrix(quat: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from unit quaternions in MoveIt order.

    quat: (..., 4) as (x, y, z, w), normalised here. Returns (..., 3, 3) with the columns the
    rotated local axes (so ``R @ p_local + t`` maps local points to the parent frame).
    """
    q = quat / quat.norm(dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    row0 = torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1)
    row1 = torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1)
    row2 = torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)
    return torch.stack([row0, row1, row2], -2)


def euler_to_quaternion(e: torch.Tensor) -> torch.Tensor:
    """(..., 3) yaw, pitch, roll -> (..., 4) unit quaternion (w, x, y, z)."""
    half = 0.5 * e
    c, s = torch.cos(half), torch.sin(half)
    cy, cp, cr = c.unbind(-1)
    sy, sp, sr = s.unbind(-1)
    return torch.stack(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ],
        dim=-1,
    )


def quat_wxyz_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) unit quaternion (w, x, y, z) -> (..., 3, 3) rotation matrix."""
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    rows = [
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def euler_to_matrix(e: torch.Tensor) -> torch.Tensor:
    """(..., 3) yaw, pitch, roll -> (..., 3, 3) ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    return quat_wxyz_to_matrix(euler_to_quaternion(e))


def matrix_to_euler(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation -> (..., 3) yaw in [-π, π), pitch in [-π/2, π/2], roll in [-π, π).

    Yaw and pitch come from the first column; roll is then read from what remains,
    ``Ry(pitch)ᵀ Rz(yaw)ᵀ R = Rx(roll)``, so the triple reproduces R even at gimbal lock
    (pitch = ±π/2), where yaw alone is arbitrary and roll absorbs it.
    """
    r00, r10, r20 = m[..., 0, 0], m[..., 1, 0], m[..., 2, 0]
    yaw = torch.atan2(r10, r00)
    pitch = torch.atan2(-r20, torch.hypot(r00, r10))
    cy, sy, cp, sp = torch.cos(yaw), torch.sin(yaw), torch.cos(pitch), torch.sin(pitch)
    r01, r11, r21 = m[..., 0, 1], m[..., 1, 1], m[..., 2, 1]
    roll_sin = sp * (cy * r01 + sy * r11) + cp * r21
    roll_cos = cy * r11 - sy * r01
    roll = torch.atan2(roll_sin, roll_cos)
    return torch.stack([wrap_angle(yaw), pitch, wrap_angle(roll)], dim=-1)


def quat_wxyz_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_wxyz_angle(qa: torch.Tensor, qb: torch.Tensor) -> torch.Tensor:
    """Rotation angle in [0, π] between unit quaternions, by the well-conditioned half-angle form.

    With s = sign(<qa, qb>), ``|qa - s qb| = 2 sin(θ/4)`` and ``|qa + s qb| = 2 cos(θ/4)``.
    """
    dot = (qa * qb).sum(-1, keepdim=True)
    qb = torch.where(dot < 0, -qb, qb)
    return 4.0 * torch.atan2((qa - qb).norm(dim=-1), (qa + qb).norm(dim=-1))


def quat_wxyz_slerp(qa: torch.Tensor, qb: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Shortest-arc spherical interpolation of unit quaternions; t (...,)."""
    dot = (qa * qb).sum(-1, keepdim=True)
    qb = torch.where(dot < 0, -qb, qb)
    half = 0.5 * quat_wxyz_angle(qa, qb)[..., None]  # the angle between qa and qb on S³
    t = t[..., None]
    sin_half = torch.sin(half)
    small = sin_half < 1e-4
    safe = torch.where(small, torch.ones_like(sin_half), sin_half)
    wa = torch.where(small, 1.0 - t, torch.sin((1.0 - t) * half) / safe)
    wb = torch.where(small, t, torch.sin(t * half) / safe)
    q = wa * qa + wb * qb
    return q / q.norm(dim=-1, keepdim=True)
