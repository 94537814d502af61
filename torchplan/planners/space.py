"""Configuration spaces: sampling, metric, interpolation and a kNN embedding, all batched.

Two spaces cover the robots torchplan plans for:

- :class:`BoxSpace` — joint vectors in an axis-aligned box, with the paper's per-dimension weights
  λ (``||q||_λ = (Σ λ_i² q_i²)^½``); any joint may be *continuous* (a revolute joint without
  limits), whose coordinate wraps around in [-π, π).
- :class:`SE3Space` — a free-flying rigid body, ``q = (x, y, z, yaw, pitch, roll)`` with
  ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``, as ``tp.Robot.free_flyer`` orders its joints.

Every space offers the same batched operations (``q: (..., dof)``): ``sample``, ``distance``,
``interpolate``, ``embed`` (points whose plain l2 distance approximates the space's metric, for
the LSH / brute-force kNN), ``contains``, ``normalize``, and a ``resolution`` for local planning:
the largest step, in the space's metric, between two configurations that are checked along a
motion. :func:`space_from_robot` derives the space, its weights and its resolution from a robot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from torchplan._rotations import (
    euler_to_matrix,
    euler_to_quaternion,
    matrix_to_euler,
    quat_wxyz_angle,
    quat_wxyz_multiply,
    quat_wxyz_slerp,
    quat_wxyz_to_matrix,
    wrap_angle,
)
from torchplan.errors import InputError, check_finite, check_tensor, describe
from torchplan.planners.sampling import hash_uniform

__all__ = [
    "BoxSpace",
    "ConfigSpace",
    "SE3Space",
    "euler_to_matrix",
    "euler_to_quaternion",
    "matrix_to_euler",
    "space_from_robot",
]

_TWO_PI = 2.0 * math.pi


def _as_vector(value, name: str, size: int | None, like: torch.Tensor | None) -> torch.Tensor:
    if not isinstance(value, torch.Tensor):
        try:
            value = torch.as_tensor(value, dtype=torch.get_default_dtype())
        except (TypeError, ValueError, RuntimeError) as exc:
            raise InputError(f"{name}: expected a 1-D sequence of numbers, got {value!r}") from exc
    if like is not None:
        value = value.to(device=like.device, dtype=like.dtype)
    check_tensor(value, name, shape=(size,) if size is not None else ("D",), floating=True)
    return check_finite(value, name)


class ConfigSpace:
    """What a planner needs from a configuration space (see the module docstring).

    Subclasses implement the batched operations below; all of them take and return tensors on
    the space's ``device`` and ``dtype``.
    """

    dof: int
    embed_dim: int
    resolution: float

    @property
    def device(self) -> torch.device:
        raise NotImplementedError

    @property
    def dtype(self) -> torch.dtype:
        raise NotImplementedError

    @property
    def extent(self) -> float:
        """The largest distance between two configurations of the space (its diameter)."""
        raise NotImplementedError

    def sample(self, index: torch.Tensor, seed: int = 0) -> torch.Tensor:
        """Uniform samples (N, dof) for global sample numbers ``index`` (N,) int64.

        A pure function of ``(seed, index)``: the same sample whatever the batch split (the
        underlying random numbers are bit-identical; transcendental functions applied to them,
        as for rotations, may round differently in the last bit on different code paths).
        """
        raise NotImplementedError

    def distance(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """The metric: a, b (..., dof) broadcastable -> (...,)."""
        raise NotImplementedError

    def delta(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """The coordinate step of the geodesic from a to b: (..., dof) -> (..., dof), in spaces
        whose geodesics are straight in coordinates (``a + t delta``, wrapped where a coordinate
        wraps). Motion bounds use it: how far each coordinate moves along a motion."""
        raise NotImplementedError

    def interpolate(self, a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The geodesic from a (t = 0) to b (t = 1): a, b (..., dof), t (...,) -> (..., dof)."""
        raise NotImplementedError

    def embed(self, q: torch.Tensor) -> torch.Tensor:
        """(..., dof) -> (..., embed_dim): points whose l2 distance approximates ``distance``."""
        raise NotImplementedError

    def contains(self, q: torch.Tensor) -> torch.Tensor:
        """(..., dof) -> (...,) bool: within the bounds (wrapping coordinates always are)."""
        raise NotImplementedError

    def perturb(self, q: torch.Tensor, noise: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """Configurations near q: q (N, dof), standard normal noise (N, dof), scale (N,).

        The step has an expected size of about ``scale`` in the metric; results stay inside the
        bounds (clamped) and canonical.
        """
        raise NotImplementedError

    def normalize(self, q: torch.Tensor) -> torch.Tensor:
        """(..., dof) -> (..., dof): wrapping coordinates brought into their canonical range."""
        raise NotImplementedError

    def to(self, device=None, dtype=None) -> ConfigSpace:
        """A copy on another device / dtype."""
        raise NotImplementedError

    def state_dict(self) -> dict:
        """Plain tensors and numbers (``torch.load(weights_only=True)`` reads them back)."""
        raise NotImplementedError

    @staticmethod
    def from_state_dict(state: dict) -> ConfigSpace:
        """Rebuild a space saved by :meth:`state_dict` (an InputError for anything else)."""
        name = "ConfigSpace.from_state_dict"
        if not isinstance(state, dict):
            raise InputError(f"{name}(state): expected a dict, got {describe(state)}")
        kind = state.get("kind")
        keys = _STATE_KEYS.get(kind) if isinstance(kind, str) else None
        if keys is None:
            raise InputError(f"{name}: unknown space kind {kind!r}; expected 'box' or 'se3'")
        missing = [k for k in keys if k not in state]
        if missing:
            raise InputError(f"{name}: the {kind!r} space lacks {missing}")
        if kind == "box":
            return BoxSpace(
                state["lower"],
                state["upper"],
                continuous=state["continuous"],
                weights=state["weights"],
                resolution=state["resolution"],
            )
        return SE3Space(
            state["lower"],
            state["upper"],
            translation_weight=state["translation_weight"],
            rotation_weight=state["rotation_weight"],
            resolution=state["resolution"],
        )


_STATE_KEYS = {
    "box": ("lower", "upper", "continuous", "weights", "resolution"),
    "se3": ("lower", "upper", "translation_weight", "rotation_weight", "resolution"),
}


def _check_extent(space: ConfigSpace, owner: str) -> None:
    """A finite diameter: the default resolution and the focus steps derive from it."""
    if not math.isfinite(space.extent):
        raise InputError(
            f"{owner}: the bounds and weights give an infinite diameter ({space.extent}); "
            "scale the coordinates down"
        )


class BoxSpace(ConfigSpace):
    """Joint vectors in a box, with weights λ and optional wrap-around (continuous) joints.

    Args:
        lower, upper: (dof,) bounds (rad or m). Ignored for continuous joints, which live in
            [-π, π).
        continuous: (dof,) bool, True for a wrap-around joint; None means none.
        weights: (dof,) positive λ of the metric ``||λ ⊙ Δq||``; None means ones. Weights in
            metres per unit (lever arms) make the metric read as metres of robot motion.
        resolution: largest step between checked states of a motion, in the metric's units;
            None means 1% of the space's diameter (OMPL's default fraction).

    The distance along a continuous joint is the shorter way round, and so is the interpolation.
    The kNN embedding maps a continuous joint θ to ``λ (cos θ, sin θ)``, whose chord length
    ``2 λ sin(Δ/2)`` is ``λ Δ`` to second order, so ``embed_dim = dof + number of continuous``.
    """

    def __init__(
        self,
        lower: torch.Tensor | Sequence[float],
        upper: torch.Tensor | Sequence[float],
        *,
        continuous: torch.Tensor | Sequence[bool] | None = None,
        weights: torch.Tensor | Sequence[float] | None = None,
        resolution: float | None = None,
    ) -> None:
        lower = _as_vector(lower, "BoxSpace(lower)", None, None)
        upper = _as_vector(upper, "BoxSpace(upper)", lower.shape[0], lower)
        dof = lower.shape[0]
        if dof == 0:
            raise InputError("BoxSpace(lower): expected at least one dimension, got shape (0,)")
        if continuous is None:
            cont = torch.zeros(dof, dtype=torch.bool, device=lower.device)
        else:
            try:
                cont = torch.as_tensor(continuous, device=lower.device)
            except (TypeError, ValueError, RuntimeError) as exc:
                raise InputError(
                    f"BoxSpace(continuous): expected {dof} bools, got {continuous!r}"
                ) from exc
            check_tensor(cont, "BoxSpace(continuous)", shape=(dof,), dtype=torch.bool)
        lower = torch.where(cont, torch.full_like(lower, -math.pi), lower)
        upper = torch.where(cont, torch.full_like(upper, math.pi), upper)
        if not bool((upper > lower).all()):
            raise InputError(
                f"BoxSpace: expected upper > lower in every bounded dimension, got lower "
                f"{lower.tolist()} and upper {upper.tolist()}"
            )
        w = (
            torch.ones_like(lower)
            if weights is None
            else _as_vector(weights, "BoxSpace(weights)", dof, lower)
        )
        if not bool((w > 0).all()):
            raise InputError(f"BoxSpace(weights): expected positive weights, got {w.tolist()}")
        self.lower, self.upper, self.continuous, self.weights = lower, upper, cont, w
        self.dof = dof
        self.embed_dim = dof + int(cont.sum())
        self._any_continuous = bool(cont.any())
        _check_extent(self, "BoxSpace")
        self.resolution = _check_resolution(resolution, 0.01 * self.extent, "BoxSpace")

    def __repr__(self) -> str:
        return (
            f"BoxSpace(dof={self.dof}, continuous={int(self.continuous.sum())}, "
            f"resolution={self.resolution:.4g}, {self.dtype}, {self.device})"
        )

    @property
    def device(self) -> torch.device:
        return self.lower.device

    @property
    def dtype(self) -> torch.dtype:
        return self.lower.dtype

    @property
    def extent(self) -> float:
        span = torch.where(
            self.continuous, torch.full_like(self.lower, math.pi), self.upper - self.lower
        )
        return float((span * self.weights).norm())

    def sample(self, index: torch.Tensor, seed: int = 0) -> torch.Tensor:
        u = hash_uniform(seed, index.to(self.device), self.dof, dtype=self.dtype)
        return torch.minimum(self.lower + u * (self.upper - self.lower), self.upper)  # rounding

    def delta(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """``b - a``, the shorter way round along continuous joints."""
        d = b - a
        return torch.where(self.continuous, wrap_angle(d), d) if self._any_continuous else d

    def distance(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return (self.delta(a, b) * self.weights).norm(dim=-1)

    def interpolate(self, a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        q = a + t[..., None] * self.delta(a, b)
        return self.normalize(q) if self._any_continuous else q

    def embed(self, q: torch.Tensor) -> torch.Tensor:
        x = q * self.weights
        if not self._any_continuous:
            return x
        cont = self.continuous
        wc = self.weights[cont]
        angles = q[..., cont]
        return torch.cat([x[..., ~cont], wc * torch.cos(angles), wc * torch.sin(angles)], dim=-1)

    def perturb(self, q: torch.Tensor, noise: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        step = noise * (scale / math.sqrt(self.dof))[:, None] / self.weights
        return self.normalize((q + step).clamp(min=self.lower, max=self.upper))

    def contains(self, q: torch.Tensor) -> torch.Tensor:
        inside = (q >= self.lower) & (q <= self.upper)
        return (inside | self.continuous).all(dim=-1) & torch.isfinite(q).all(dim=-1)

    def normalize(self, q: torch.Tensor) -> torch.Tensor:
        if not self._any_continuous:
            return q
        return torch.where(self.continuous, wrap_angle(q), q)

    def to(self, device=None, dtype=None) -> BoxSpace:
        dtype = dtype or self.dtype
        return BoxSpace(
            self.lower.to(device=device, dtype=dtype),
            self.upper.to(device=device, dtype=dtype),
            continuous=self.continuous.to(device=device),
            weights=self.weights.to(device=device, dtype=dtype),
            resolution=self.resolution,
        )

    def state_dict(self) -> dict:
        return {
            "kind": "box",
            "lower": self.lower,
            "upper": self.upper,
            "continuous": self.continuous,
            "weights": self.weights,
            "resolution": self.resolution,
        }


class SE3Space(ConfigSpace):
    """A free-flying rigid body: ``q = (x, y, z, yaw, pitch, roll)``.

    Args:
        lower, upper: (3,) bounds on the translation (m).
        translation_weight: λ of the translation, a float or (3,).
        rotation_weight: metres per radian of rotation, e.g. the body's radius (the largest
            distance of its surface from its origin): then ``rotation_weight * θ`` bounds how far
            a point of the body moves under a rotation by θ.
        resolution: largest step between checked states, in the metric's units; None means 1%
            of the space's diameter.

    Why not the Euler coordinates themselves. The paper treats the angles as Euclidean
    coordinates. That metric is not invariant (a yaw step near pitch = ±π/2 barely moves the body,
    one at pitch = 0 moves it fully), and straight lines in Euler angles are not the shortest
    rotations: a motion that should turn by 10° may swing through 180° in between, which wastes
    collision checks and misses short edges. So this space keeps Euler angles only as its chart
    (the robot's joints) and works on rotations:

    - metric: ``d = (λ_t² |Δx|² + λ_r² θ²)^½`` with θ the geodesic angle between the rotations
      (``2 acos |<qa, qb>|``, computed in a well-conditioned half-angle form);
    - interpolation: linear in x and slerp on the quaternions, mapped back to the Euler chart —
      the geodesic of that metric, so ``d(q(s), q(t)) = |s - t| d(q0, q1)``;
    - kNN embedding: ``(λ_t x, λ_r R / √2)`` with R the 3x3 matrix (12 numbers). The chord
      ``|R_a - R_b|_F / √2 = 2 sin(θ/2)`` is monotone in θ on [0, π] and equals θ to second
      order. A sign-canonicalised quaternion (7 numbers) would also do, but its chart cuts
      SO(3) at 180° rotations, where two nearly equal rotations land far apart; the matrix has no
      such seam.
    - sampling: uniform translation, uniform rotation (Shoemake's quaternion construction).
    """

    def __init__(
        self,
        lower: torch.Tensor | Sequence[float],
        upper: torch.Tensor | Sequence[float],
        *,
        translation_weight: float | torch.Tensor | Sequence[float] = 1.0,
        rotation_weight: float = 1.0,
        resolution: float | None = None,
    ) -> None:
        lower = _as_vector(lower, "SE3Space(lower)", 3, None)
        upper = _as_vector(upper, "SE3Space(upper)", 3, lower)
        if not bool((upper > lower).all()):
            raise InputError(
                f"SE3Space: expected upper > lower, got lower {lower.tolist()} and upper "
                f"{upper.tolist()}"
            )
        if isinstance(translation_weight, (int, float)):
            translation_weight = [float(translation_weight)] * 3
        wt = _as_vector(translation_weight, "SE3Space(translation_weight)", 3, lower)
        if not bool((wt > 0).all()):
            raise InputError(f"SE3Space(translation_weight): expected positive, got {wt.tolist()}")
        if isinstance(rotation_weight, torch.Tensor) and rotation_weight.numel() == 1:
            rotation_weight = rotation_weight.item()
        if isinstance(rotation_weight, bool) or not isinstance(rotation_weight, (int, float)):
            raise InputError(
                f"SE3Space(rotation_weight): expected a positive float, got {rotation_weight!r}"
            )
        rotation_weight = float(rotation_weight)
        if not (rotation_weight > 0 and math.isfinite(rotation_weight)):
            raise InputError(
                f"SE3Space(rotation_weight): expected a positive float, got {rotation_weight}"
            )
        self.lower, self.upper, self.translation_weight = lower, upper, wt
        self.rotation_weight = rotation_weight
        self.dof = 6
        self.embed_dim = 12
        _check_extent(self, "SE3Space")
        self.resolution = _check_resolution(resolution, 0.01 * self.extent, "SE3Space")

    def __repr__(self) -> str:
        return (
            f"SE3Space(rotation_weight={self.rotation_weight:.4g}, "
            f"resolution={self.resolution:.4g}, {self.dtype}, {self.device})"
        )

    @property
    def device(self) -> torch.device:
        return self.lower.device

    @property
    def dtype(self) -> torch.dtype:
        return self.lower.dtype

    @property
    def extent(self) -> float:
        t = float(((self.upper - self.lower) * self.translation_weight).norm())
        return math.hypot(t, self.rotation_weight * math.pi)

    def sample(self, index: torch.Tensor, seed: int = 0) -> torch.Tensor:
        u = hash_uniform(seed, index.to(self.device), 6, dtype=self.dtype)
        xyz = torch.minimum(self.lower + u[:, :3] * (self.upper - self.lower), self.upper)
        u1, u2, u3 = u[:, 3], _TWO_PI * u[:, 4], _TWO_PI * u[:, 5]
        a, b = torch.sqrt(1.0 - u1), torch.sqrt(u1)
        quat = torch.stack(
            [b * torch.cos(u3), a * torch.sin(u2), a * torch.cos(u2), b * torch.sin(u3)], -1
        )
        return torch.cat([xyz, matrix_to_euler(quat_wxyz_to_matrix(quat))], dim=-1)

    def distance(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        dt = ((b[..., :3] - a[..., :3]) * self.translation_weight).square().sum(-1)
        theta = quat_wxyz_angle(euler_to_quaternion(a[..., 3:]), euler_to_quaternion(b[..., 3:]))
        return torch.sqrt(dt + (self.rotation_weight * theta).square())

    def interpolate(self, a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        xyz = a[..., :3] + t[..., None] * (b[..., :3] - a[..., :3])
        qa, qb = euler_to_quaternion(a[..., 3:]), euler_to_quaternion(b[..., 3:])
        qa, qb = torch.broadcast_tensors(qa, qb)
        euler = matrix_to_euler(quat_wxyz_to_matrix(quat_wxyz_slerp(qa, qb, t)))
        xyz, euler = torch.broadcast_tensors(xyz, euler)
        return torch.cat([xyz, euler], dim=-1)

    def embed(self, q: torch.Tensor) -> torch.Tensor:
        rot = euler_to_matrix(q[..., 3:]).flatten(-2) * (self.rotation_weight / math.sqrt(2.0))
        return torch.cat([q[..., :3] * self.translation_weight, rot], dim=-1)

    def perturb(self, q: torch.Tensor, noise: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        s = (scale / math.sqrt(6.0))[:, None]
        xyz = (q[:, :3] + noise[:, :3] * s / self.translation_weight).clamp(
            min=self.lower, max=self.upper
        )
        omega = noise[:, 3:] * s / self.rotation_weight  # rotation vector, body frame
        angle = omega.norm(dim=-1, keepdim=True)
        axis = omega / angle.clamp(min=1e-12)
        dq = torch.cat([torch.cos(0.5 * angle), torch.sin(0.5 * angle) * axis], -1)
        rot = quat_wxyz_multiply(euler_to_quaternion(q[:, 3:]), dq)
        return torch.cat([xyz, matrix_to_euler(quat_wxyz_to_matrix(rot))], -1)

    def contains(self, q: torch.Tensor) -> torch.Tensor:
        xyz = ((q[..., :3] >= self.lower) & (q[..., :3] <= self.upper)).all(-1)
        pitch = q[..., 4].abs() <= 0.5 * math.pi
        return xyz & pitch & torch.isfinite(q).all(-1)

    def normalize(self, q: torch.Tensor) -> torch.Tensor:
        return torch.cat(
            [q[..., :3], wrap_angle(q[..., 3:4]), q[..., 4:5], wrap_angle(q[..., 5:6])], -1
        )

    def to(self, device=None, dtype=None) -> SE3Space:
        dtype = dtype or self.dtype
        return SE3Space(
            self.lower.to(device=device, dtype=dtype),
            self.upper.to(device=device, dtype=dtype),
            translation_weight=self.translation_weight.to(device=device, dtype=dtype),
            rotation_weight=self.rotation_weight,
            resolution=self.resolution,
        )

    def state_dict(self) -> dict:
        return {
            "kind": "se3",
            "lower": self.lower,
            "upper": self.upper,
            "translation_weight": self.translation_weight,
            "rotation_weight": self.rotation_weight,
            "resolution": self.resolution,
        }


def _check_resolution(resolution: float | None, default: float, owner: str) -> float:
    if resolution is None:
        return float(default)
    if isinstance(resolution, bool) or not isinstance(resolution, (int, float)):
        raise InputError(
            f"{owner}(resolution): expected a positive float or None, got {resolution!r}"
        )
    if not (resolution > 0 and math.isfinite(resolution)):
        raise InputError(
            f"{owner}(resolution): expected a positive float or None, got {resolution}"
        )
    return float(resolution)


def space_from_robot(
    robot, *, resolution: float | None = None, num_probes: int = 32
) -> ConfigSpace:
    """The configuration space of a ``tp.Robot``, with weights and resolution from its spheres.

    - A free flyer gets an :class:`SE3Space` on its translation bounds, with rotation weight =
      the largest distance of a sphere's surface from the body origin.
    - Any other robot gets a :class:`BoxSpace` on its joint limits (continuous joints wrap), with
      λ_i = the fastest any sphere moves per unit of joint i (finite differences at
      ``num_probes`` sample configurations, a pure function of the robot): the metric then reads
      as metres of sphere motion, as the paper's weights intend.

    The default resolution is the smallest sphere radius: a step of the metric moves the spheres
    by about that much, so consecutive checked poses of every sphere overlap. (The worst case,
    all joints adding up, is √dof times more for a BoxSpace.)

    Robots without spheres fall back to unit weights and the spaces' default resolution.
    """
    for attr in ("lower", "upper", "continuous"):
        if not isinstance(getattr(robot, attr, None), torch.Tensor):
            raise InputError(
                f"space_from_robot(robot): expected a tp.Robot (with lower, upper and continuous "
                f"tensors), got {describe(robot)}"
            )
    lower = robot.lower.detach()
    upper = robot.upper.detach()
    dtype = lower.dtype if lower.is_floating_point() else torch.get_default_dtype()
    lower, upper = lower.to(dtype), upper.to(dtype)
    if getattr(robot, "is_free_flyer", False):
        space = SE3Space(lower[:3], upper[:3])
        try:
            centre = torch.zeros(1, 6, dtype=dtype, device=lower.device)
            centre[0, :3] = 0.5 * (lower[:3] + upper[:3])
            spheres = robot.spheres(centre)[0]
        except Exception:  # a robot without spheres: keep the defaults
            return (
                space
                if resolution is None
                else SE3Space(lower[:3], upper[:3], resolution=resolution)
            )
        radius = float(((spheres[:, :3] - centre[0, :3]).norm(dim=-1) + spheres[:, 3]).max())
        r_min = float(spheres[:, 3].clamp(min=0).min())
        radius = max(radius, 1e-6)
        res = resolution if resolution is not None else max(r_min, 1e-3 * radius)
        return SE3Space(lower[:3], upper[:3], rotation_weight=radius, resolution=res)

    continuous = robot.continuous.to(device=lower.device, dtype=torch.bool)
    dof = lower.shape[0]
    finite_lower = torch.where(continuous, torch.full_like(lower, -math.pi), lower)
    finite_upper = torch.where(continuous, torch.full_like(upper, math.pi), upper)
    base = BoxSpace(finite_lower, finite_upper, continuous=continuous, resolution=resolution)
    try:
        probes = base.sample(torch.arange(num_probes, device=lower.device), seed=0x5EED)
        eps = 1e-3
        steps = torch.eye(dof, dtype=dtype, device=lower.device) * eps
        moved = (probes[:, None, :] + steps[None]).clamp(min=finite_lower, max=finite_upper)
        q = torch.cat([probes, moved.reshape(-1, dof)])
        spheres = robot.spheres(q)
    except Exception:
        return base
    s = spheres.shape[1]
    at = spheres[:num_probes, :, :3]
    shifted = spheres[num_probes:, :, :3].reshape(num_probes, dof, s, 3)
    dq = (moved - probes[:, None, :]).abs().amax(-1).clamp(min=1e-12)  # (num_probes, dof)
    rate = (shifted - at[:, None]).norm(dim=-1).amax(-1) / dq  # (num_probes, dof)
    weights = rate.amax(0)
    weights = weights.clamp(min=1e-3 * float(weights.max().clamp(min=1e-9)))
    r_min = float(spheres[..., 3].clamp(min=0).min())
    space = BoxSpace(finite_lower, finite_upper, continuous=continuous, weights=weights)
    res = resolution if resolution is not None else (r_min if r_min > 0 else None)
    if res is None:
        return space
    return BoxSpace(
        finite_lower, finite_upper, continuous=continuous, weights=weights, resolution=res
    )
