"""A lean batched forward-kinematics path for posing spheres.

pytorch-kinematics builds a 4x4 transform for every frame and composes them all with batched
4x4 matmuls; collision checking needs only the sphere centres. This module precomputes, once,
in float64:

* **bodies**: links joined by fixed (or frozen) joints move together, so they are merged into one
  rigid body driven by a single joint. A body frame is ``F = F_parent @ A @ M(theta)`` with ``A``
  constant and the joint axis rotated onto z, so ``M`` is a rotation about z (two columns mixed
  by cos and sin) or a translation along z (one column scaled), not a 4x4 product.
* frames are stored **feature-major**, ``(12, B)`` = the three rotation columns and the
  translation, so every per-body operation runs on contiguous rows, and ``F_parent @ A`` is one
  ``(12, 12) @ (12, B)`` product.
* **spheres**: the centre of a sphere fixed in body b is linear in b's 12 frame numbers, so all
  S spheres of all bodies are posed by a single GEMM ``(B, 12 n_bodies) @ (12 n_bodies, 4 S)``
  whose bias carries the radii (and the spheres of the fixed root body): the output is
  ``(B, S, 4)`` directly, with no per-sphere 4x4 and no concatenation. Without autograd the
  batch runs in row blocks that stay in cache, each written straight into its output rows.

``link_transforms`` gives every link's 4x4 the same way (for tests, and for FK without
pytorch-kinematics); ``pose_spheres`` gives the spheres. Both are differentiable with autograd.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["KinematicModel", "LinkDrive"]


@dataclass(frozen=True)
class LinkDrive:
    """How the joint into a link moves: ``theta = mult * q[:, dof] + offset``, or a constant.

    ``dof = -1`` means the joint does not move (fixed, or frozen at ``offset``).
    """

    kind: str  # "fixed", "revolute", "prismatic"
    dof: int
    mult: float = 1.0
    offset: float = 0.0


def _z_to_axis(axis: np.ndarray) -> np.ndarray:
    """A rotation whose third column is ``axis`` (identity when the axis is +z)."""
    axis = axis / np.linalg.norm(axis)
    if np.allclose(axis, [0.0, 0.0, 1.0], atol=1e-12):
        return np.eye(3)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, axis)
    x /= np.linalg.norm(x)
    y = np.cross(axis, x)
    return np.stack([x, y, axis], axis=1)


def _motion(kind: str, axis: np.ndarray, value: float) -> np.ndarray:
    """4x4 of a joint held at a constant value (frozen joints)."""
    T = np.eye(4)
    if kind == "revolute":
        a = axis / np.linalg.norm(axis)
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        T[:3, :3] = np.eye(3) + math.sin(value) * K + (1 - math.cos(value)) * (K @ K)
    elif kind == "prismatic":
        T[:3, 3] = axis / np.linalg.norm(axis) * value
    return T


def _as_vec(T: np.ndarray) -> np.ndarray:
    """4x4 -> the 12-vector (R[:, 0], R[:, 1], R[:, 2], t)."""
    return np.concatenate([T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3]])


def _compose_matrix(A: np.ndarray) -> np.ndarray:
    """(12, 12) ``C`` with ``vec(F @ A) = C @ vec(F)`` for any frame F (A a constant 4x4)."""
    C = np.zeros((12, 12))
    for i in range(3):
        for k in range(3):
            for j in range(3):
                C[3 * k + i, 3 * j + i] = A[j, k]
        for j in range(3):
            C[9 + i, 3 * j + i] = A[j, 3]
        C[9 + i, 9 + i] = 1.0
    return C


def _rigid_bodies(parents, axes, origins, drives):
    """Merge links joined by joints that do not move into rigid bodies.

    Returns (link_body (L,), link_local (L,) T_body_link, body_parent, body_A, body_drive): a
    body frame is ``F = F_parent @ A @ M(theta)`` with the joint axis rotated onto z.
    """
    L = len(parents)
    link_body = [0] * L
    link_local = [np.eye(4) for _ in range(L)]  # T_body_link
    body_parent: list[int] = []
    body_A: list[np.ndarray] = []
    body_drive: list[LinkDrive] = []
    for i in range(L):
        p, drive = parents[i], drives[i]
        if p < 0:
            link_body[i] = len(body_parent)
            body_parent.append(-1)
            body_A.append(origins[i])
            body_drive.append(LinkDrive("fixed", -1))
        elif drive.dof < 0:  # rigidly attached to the parent's body
            link_body[i] = link_body[p]
            link_local[i] = link_local[p] @ origins[i] @ _motion(drive.kind, axes[i], drive.offset)
        else:
            P = np.eye(4)
            P[:3, :3] = _z_to_axis(axes[i])
            link_body[i] = len(body_parent)
            body_parent.append(link_body[p])
            body_A.append(link_local[p] @ origins[i] @ P)
            body_drive.append(drive)
            link_local[i] = P.T.copy()
    if body_parent.count(-1) != 1 or body_parent[0] != -1:
        raise AssertionError("expected a single root link first")
    return link_body, link_local, body_parent, body_A, body_drive


def _sphere_gemm(sphere_bodies, link_body, link_local, T_root, sphere_links, centres, radii):
    """(W, bias) of the sphere GEMM: out (B, 4S) = X^T (B, 12 n) @ W (12 n, 4S) + bias."""
    S = len(sphere_links)
    slot = {b: n for n, b in enumerate(sphere_bodies)}
    W = np.zeros((12 * len(sphere_bodies), 4 * S))
    bias = np.zeros(4 * S)
    for s in range(S):
        T = link_local[sphere_links[s]]
        c = T[:3, :3] @ centres[s] + T[:3, 3]  # centre in the body frame
        b = link_body[sphere_links[s]]
        bias[4 * s + 3] = radii[s]
        if b == 0:
            bias[4 * s : 4 * s + 3] = T_root[:3, :3] @ c + T_root[:3, 3]
            continue
        row = 12 * slot[b]
        for i in range(3):
            for j in range(3):
                W[row + 3 * j + i, 4 * s + i] = c[j]
            W[row + 9 + i, 4 * s + i] = 1.0
    return W, bias


def _link_gemm(all_bodies, link_body, link_local, T_root):
    """(W_link, bias_link) of the link GEMM: (B, 12 L) = X_all^T @ W_link + bias_link."""
    L = len(link_body)
    root_vec = _as_vec(T_root)
    all_slot = {b: n for n, b in enumerate(all_bodies)}
    W_link = np.zeros((12 * len(all_bodies), 12 * L))
    bias_link = np.zeros(12 * L)
    for k in range(L):
        C = _compose_matrix(link_local[k])
        b = link_body[k]
        if b == 0:
            bias_link[12 * k : 12 * k + 12] = C @ root_vec
        else:
            W_link[12 * all_slot[b] : 12 * all_slot[b] + 12, 12 * k : 12 * k + 12] = C.T
    return W_link, bias_link


class KinematicModel:
    """Precomputed rigid bodies and the sphere GEMM of a robot (see the module docstring).

    Args:
        parents: (L,) parent link index, -1 for the root; parents come first.
        axes, origins: per link, the joint into it: (3,) axis, (4, 4) origin.
        drives: per link, a :class:`LinkDrive`.
        sphere_links: (S,) link of each sphere, sorted as :meth:`sphere_order` requires.
        sphere_centres: (S, 3) centres in their link's frame.
        sphere_radii: (S,) radii.
    """

    def __init__(
        self,
        parents: list[int],
        axes: list[np.ndarray],
        origins: list[np.ndarray],
        drives: list[LinkDrive],
        sphere_links: np.ndarray,
        sphere_centres: np.ndarray,
        sphere_radii: np.ndarray,
    ):
        L = len(parents)
        link_body, link_local, body_parent, body_A, body_drive = _rigid_bodies(
            parents, axes, origins, drives
        )
        self.num_links = L
        self.link_body = link_body
        self.num_bodies = len(body_parent)

        sphere_links = np.asarray(sphere_links, dtype=np.int64).reshape(-1)
        S = len(sphere_links)
        if not np.array_equal(self.sphere_order(sphere_links), np.arange(S)):
            raise AssertionError("spheres must be sorted by KinematicModel.sphere_order")
        centres = np.asarray(sphere_centres, dtype=np.float64).reshape(S, 3)
        radii = np.asarray(sphere_radii, dtype=np.float64).reshape(S)
        self.num_spheres = S

        # bodies to compute: those carrying spheres and their ancestors (for pose_spheres), or
        # all moving bodies (for link_transforms); each gets 12 rows of the frame matrix
        carrying = {link_body[k] for k in sphere_links}
        needed = set()
        for b in carrying:
            while b > 0 and b not in needed:
                needed.add(b)
                b = body_parent[b]
        self.body_parent = body_parent
        self.body_drive = body_drive
        self.sphere_bodies = sorted(needed)  # moving bodies, in order (parents first)
        self.all_bodies = list(range(1, self.num_bodies))
        W, bias = _sphere_gemm(
            self.sphere_bodies, link_body, link_local, body_A[0], sphere_links, centres, radii
        )
        W_link, bias_link = _link_gemm(self.all_bodies, link_body, link_local, body_A[0])
        self._f64 = {
            "compose": np.stack([_compose_matrix(A) for A in body_A]),  # (nb, 12, 12)
            "root": _as_vec(body_A[0]),
            "W": W,
            "bias": bias,
            "W_link": W_link,
            "bias_link": bias_link,
            "sphere_local": centres,
            "radii": radii,
        }
        self.device = torch.device("cpu")
        self.dtype = torch.float32
        self.chunk = 8192  # rows per block of pose_spheres (cpu cache); larger on cuda
        self._materialise()

    def sphere_order(self, sphere_links: np.ndarray) -> np.ndarray:
        """The stable order grouping spheres by body, then link (what the model requires)."""
        sphere_links = np.asarray(sphere_links, dtype=np.int64).reshape(-1)
        body = np.array([self.link_body[k] for k in sphere_links], dtype=np.int64)
        return np.lexsort((np.arange(len(sphere_links)), sphere_links, body))

    def _materialise(self) -> None:
        kw = {"device": self.device, "dtype": self.dtype}
        self._t = {name: torch.as_tensor(value, **kw) for name, value in self._f64.items()}

    def to(self, device=None, dtype=None) -> KinematicModel:
        """A copy on ``device`` with floating tensors in ``dtype`` (rebuilt from float64)."""
        new = object.__new__(KinematicModel)
        new.__dict__.update(self.__dict__)
        new.device = torch.device(device) if device is not None else self.device
        new.dtype = dtype if dtype is not None else self.dtype
        new.chunk = 8192 if new.device.type == "cpu" else 1 << 20
        new._materialise()
        return new

    def _frames(
        self, q: torch.Tensor, bodies: list[int], buf: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Feature-major frames (12 len(bodies), B) of the given moving bodies.

        With ``buf`` (12 len(bodies), >= B), no autograd: frames are written into it in place.
        """
        B = q.shape[0]
        compose, root = self._t["compose"], self._t["root"]
        qt = q.T.contiguous()  # (dof, B): one row per joint
        if buf is not None:
            X = buf[:, :B]
        frames: dict[int, torch.Tensor] = {}
        for n, b in enumerate(bodies):
            parent, drive = self.body_parent[b], self.body_drive[b]
            if parent == 0:
                x1 = (compose[b] @ root).unsqueeze(1)  # (12, 1), broadcast over B
            else:
                x1 = compose[b] @ frames[parent]  # (12, B)
            theta = qt[drive.dof]
            if drive.mult != 1.0:
                theta = theta * drive.mult
            if drive.offset != 0.0:
                theta = theta + drive.offset
            if buf is None:
                if drive.kind == "revolute":
                    c, s = torch.cos(theta), torch.sin(theta)
                    x, y = x1[0:3], x1[3:6]
                    rest = x1[6:12].expand(6, B)
                    frames[b] = torch.cat((x * c + y * s, y * c - x * s, rest), dim=0)
                else:  # prismatic along the body's z
                    z = x1[6:9]
                    frames[b] = torch.cat((x1[0:9].expand(9, B), x1[9:12] + z * theta), dim=0)
                continue
            f = X[12 * n : 12 * n + 12]
            if drive.kind == "revolute":
                c, s = torch.cos(theta), torch.sin(theta)
                x, y = x1[0:3], x1[3:6]
                torch.mul(x, c, out=f[0:3])
                f[0:3].addcmul_(y, s)
                torch.mul(y, c, out=f[3:6])
                f[3:6].addcmul_(x, s, value=-1.0)
                f[6:12].copy_(x1[6:12])
            else:
                f[0:9].copy_(x1[0:9])
                torch.addcmul(x1[9:12], x1[6:9], theta, out=f[9:12])
            frames[b] = f
        if buf is not None:
            return X
        return torch.cat([frames[b] for b in bodies], dim=0) if bodies else q.new_zeros((0, B))

    def pose_spheres(self, q: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """World spheres (B, S, 4) as (x, y, z, r) for configurations q (B, dof).

        ``out``: an optional contiguous (B, S, 4) tensor to write into (saves an allocation).
        """
        B, S = q.shape[0], self.num_spheres
        W, bias = self._t["W"], self._t["bias"]
        if out is not None:
            flat = out.view(B, 4 * S)
        if not self.sphere_bodies:  # every sphere on the fixed root
            result = bias.expand(B, 4 * S)
            if out is None:
                return result.reshape(B, S, 4).clone()
            flat.copy_(result)
            return out
        if q.requires_grad and torch.is_grad_enabled():
            X = self._frames(q, self.sphere_bodies)
            if out is None:
                return torch.addmm(bias, X.T, W).view(B, S, 4)
            torch.addmm(bias, X.T, W, out=flat)
            return out
        # without autograd: row chunks, so each chunk's frames stay in cache, written straight
        # into their (contiguous) rows of the output
        if out is None:
            out = q.new_empty((B, S, 4))
            flat = out.view(B, 4 * S)
        buf = q.new_empty((12 * len(self.sphere_bodies), min(B, self.chunk)))
        for s in range(0, B, self.chunk):
            X = self._frames(q[s : s + self.chunk], self.sphere_bodies, buf)
            torch.addmm(bias, X.T, W, out=flat[s : s + self.chunk])
        return out

    def link_transforms(self, q: torch.Tensor) -> torch.Tensor:
        """World transforms (B, L, 4, 4) of every link."""
        B, L = q.shape[0], self.num_links
        X = self._frames(q, self.all_bodies)
        if self.all_bodies:
            Y = torch.addmm(self._t["bias_link"], X.T, self._t["W_link"])
        else:
            Y = self._t["bias_link"].expand(B, 12 * L)
        Y = Y.view(B, L, 12)
        out = q.new_zeros((B, L, 4, 4))
        out[..., :3, :3] = Y[..., :9].view(B, L, 3, 3).transpose(-1, -2)
        out[..., :3, 3] = Y[..., 9:]
        out[..., 3, 3] = 1.0
        return out
