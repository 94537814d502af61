"""Certified local planning: motions proven collision-free from clearances and motion bounds.

Checking a motion at states a fixed step apart can miss an obstacle between two of them. Here a
motion is *certified* instead, from two facts about a sphere robot:

- **how far its spheres can move.** Along a straight joint-space motion ``q0 + t Δq`` a sphere
  centre moves at most ``t Σ_j |Δq_j| C_js``, where ``C_js`` bounds the distance of sphere s from
  the axis of joint j over every configuration of the joints between them (1 for a prismatic
  joint). :func:`motion_bound` computes the ``C`` once from the robot's kinematic tree: going up
  from the sphere's link it keeps a ball that holds every position the centre can take in the
  current link's frame (a revolute joint below turns the ball's centre onto its axis and widens
  the ball by the distance it had from it), and the distance of that ball to joint j's axis is
  ``C_js``. For a self-collision pair only the joints that move one sphere and not the other
  change their distance (a common ancestor moves both rigidly), so a pair gets its own bound.
  A free flyer moving along the SE(3) geodesic (linear translation, slerp) moves a point at
  distance ``ρ`` from its origin by at most ``|Δx| + θ ρ``.
- **how far each sphere is from collision.** :class:`SphereClearance` gives, per configuration,
  each sphere's signed distance to the world and each block of self-collision pairs' smallest
  gap, less the checker's margin. Distances to the world are 1-Lipschitz in a sphere's centre.

A state at parameter t with clearances ``d_c`` and bounds ``L_c`` (metres per unit of t on that
motion) is therefore collision-free on ``[t - ρ, t + ρ]`` with ``ρ = min_c d_c / L_c``.
:func:`certify_motions` covers every motion ``[0, 1]`` with such intervals, batched over all
motions: it evaluates the clearance at the uncovered gaps, a few new states per gap and round,
until every motion is covered (certified), a state in collision is found (blocked), or a gap is
left whose sweep ``L · length`` is below ``tolerance`` metres between two states that both
clear less than ``tolerance`` (rejected as too close to call: only motions that pass within
``tolerance`` of contact, beyond the margin, can be rejected wrongly, and no motion is ever
accepted wrongly). Rounds are bounded by ``max_rounds`` (then the motion is rejected too).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import torch

from torchplan._rotations import euler_to_quaternion, quat_wxyz_angle
from torchplan._segments import segments
from torchplan.errors import InputError
from torchplan.planners.space import BoxSpace, ConfigSpace, SE3Space

__all__ = [
    "MotionBound",
    "MotionCertifier",
    "SphereClearance",
    "certify_motions",
    "motion_bound",
    "world_lipschitz",
]

# clearances are lowered by this much (m) to absorb float rounding of the distances
_SLACK = 1e-5


class MotionBound:
    """Bounds on how much each clearance constraint can change along motions of a space.

    Attributes:
        kind: ``"joint"`` (straight motions in joint space, a :class:`BoxSpace`) or ``"se3"``
            (the :class:`SE3Space` geodesic of a free flyer).
        coeff: joint: (dof, C) metres per unit of |Δq_j| for each of the C constraints (robot
            spheres, then self-collision blocks); se3: (2, C), rows (a_c, b_c) with the bound
            ``a_c |Δx| + b_c θ`` (a sphere: a = 1, b = its centre's distance ρ from the body
            origin, both times the world's Lipschitz factor).
    """

    def __init__(self, kind: str, coeff: torch.Tensor) -> None:
        self.kind, self.coeff = kind, coeff

    @property
    def num_constraints(self) -> int:
        return self.coeff.shape[-1]

    def to(self, device=None, dtype=None) -> MotionBound:
        return MotionBound(self.kind, self.coeff.to(device=device, dtype=dtype))

    def scaled(self, factor: torch.Tensor) -> MotionBound:
        """The bound with constraint c's rate multiplied by ``factor[c]`` (C,)."""
        return MotionBound(self.kind, self.coeff * factor.to(self.coeff)[None, :])

    def __call__(self, space: ConfigSpace, q0: torch.Tensor, q1: torch.Tensor) -> torch.Tensor:
        """(E, dof) endpoints -> (E, C): metres each constraint's clearance may drop over the
        whole motion (it changes by at most ``|s - t|`` times that between fractions s and t)."""
        coeff = self.coeff.to(device=q0.device, dtype=q0.dtype)
        if self.kind == "se3":
            shift = (q1[:, :3] - q0[:, :3]).norm(dim=-1, keepdim=True)
            theta = quat_wxyz_angle(euler_to_quaternion(q0[:, 3:]), euler_to_quaternion(q1[:, 3:]))
            return shift * coeff[0] + theta[:, None] * coeff[1]
        delta = (space._delta(q0, q1)).abs()
        return delta @ coeff


def _ancestry(parents: list[int], link: int) -> list[int]:
    """Links from ``link`` up to the root, ``link`` first."""
    out = []
    while link >= 0:
        out.append(link)
        link = parents[link]
    return out


def _joint_lever_arms(robot) -> tuple[np.ndarray, np.ndarray, list[set[int]]]:
    """Per sphere and moving link k: the bound U[s, k] on the sphere's distance from joint k's
    axis (1 for prismatic), its drive's dof and |multiplier|, and each sphere's moving links.

    Returns ``contrib`` (S, L) = |mult_k| U[s, k] (0 where k does not move s), ``link_dof`` (L,)
    (-1 for links whose joint does not move), and the ancestor sets of moving links per sphere.
    """
    desc, drives = robot._desc, robot._drives
    parents = list(desc.parents)
    lower = robot._f64["lower"]
    upper = robot._f64["upper"]
    local = np.asarray(robot._f64["spheres_local"], dtype=np.float64)
    sphere_links = np.asarray(robot._sphere_links_np)
    n_links = len(parents)
    contrib = np.zeros((local.shape[0], n_links))
    link_dof = np.array([d.dof for d in drives])
    moving: list[set[int]] = []
    for s in range(local.shape[0]):
        f = local[s, :3].copy()  # centre of the ball of possible positions, in link k's frame
        rho = 0.0
        chain = _ancestry(parents, int(sphere_links[s]))
        mine = set()
        for k in chain:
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
        moving.append(mine)
    return contrib, link_dof, moving


def _frozen(kind: str, axis: np.ndarray, value: float, f: np.ndarray) -> np.ndarray:
    if kind == "prismatic":
        return f + value * axis
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rot = np.eye(3) + math.sin(value) * k + (1 - math.cos(value)) * (k @ k)
    return rot @ f


def self_pair_blocks(robot, self_collision: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
    """The robot's self-collision pairs grouped by link pair: a list of (first, second) sphere
    index arrays, one per link pair (the clearance constraints after the spheres)."""
    pairs = getattr(robot, "self_collision_pairs", None)
    if pairs is None or not self_collision or pairs.shape[0] == 0:
        return []
    pairs = pairs.detach().cpu().numpy().astype(np.int64)
    links = robot.sphere_links.detach().cpu().numpy().astype(np.int64)
    a, b = pairs[:, 0], pairs[:, 1]
    swap = links[a] > links[b]
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    key = links[a] * (int(links.max()) + 1) + links[b]
    blocks = []
    for value in np.unique(key):
        sel = key == value
        blocks.append((a[sel], b[sel]))
    return blocks


def motion_bound(robot, space: ConfigSpace, *, self_collision: bool = True) -> MotionBound | None:
    """The :class:`MotionBound` of a ``tp.Robot`` in ``space``, or None when it cannot be
    derived (an unknown robot type, or a space whose motions are not the robot's joints moving
    straight / a free flyer's geodesic).

    Constraints are the robot's spheres (world clearance) followed by its self-collision pairs
    grouped by link pair (see :func:`self_pair_blocks`); with ``self_collision=False`` only the
    spheres.
    """
    device, dtype = space.device, space.dtype
    needed = ("_desc", "_drives", "_f64", "_sphere_links_np")
    if not all(hasattr(robot, a) for a in needed):
        return None
    if getattr(robot, "is_free_flyer", False):
        if not isinstance(space, SE3Space):
            return None
        # the free flyer's spheres sit on its last link, whose frame is (x, R): measure each
        # centre's distance from the body origin at the identity pose (any fixed offsets of the
        # chain included), rather than trusting the link-local rows
        q = torch.zeros(1, 6, dtype=torch.float64)
        ff = robot.to(device="cpu", dtype=torch.float64)
        rho = ff.spheres(q)[0, :, :3].norm(dim=-1)
        n_blocks = len(self_pair_blocks(robot, self_collision))
        coeff = torch.zeros(2, rho.shape[0] + n_blocks, dtype=torch.float64)
        coeff[0, : rho.shape[0]] = 1.0  # a rigid body's self gaps do not change: rate 0
        coeff[1, : rho.shape[0]] = rho
        return MotionBound("se3", coeff.to(device=device, dtype=dtype))
    if not isinstance(space, BoxSpace) or space.dof != robot.dof:
        return None
    contrib, link_dof, moving = _joint_lever_arms(robot)
    dof = robot.dof
    n_spheres = contrib.shape[0]
    per_dof = np.zeros((dof, contrib.shape[1]))
    for k, j in enumerate(link_dof):
        if j >= 0:
            per_dof[j, k] = 1.0
    sphere_coeff = per_dof @ contrib.T  # (dof, S)
    columns = [sphere_coeff]
    for first, second in self_pair_blocks(robot, self_collision):
        block = np.zeros((dof, first.shape[0]))
        for i, (a, b) in enumerate(zip(first.tolist(), second.tolist())):
            only_a = [k for k in moving[a] if k not in moving[b]]
            only_b = [k for k in moving[b] if k not in moving[a]]
            rel = np.zeros(contrib.shape[1])
            rel[only_a] += contrib[a, only_a]
            rel[only_b] += contrib[b, only_b]
            block[:, i] = per_dof @ rel
        columns.append(block.max(axis=1, keepdims=True))  # max per dof bounds the max of sums
    coeff = np.concatenate(columns, axis=1)
    assert coeff.shape == (dof, n_spheres + len(columns) - 1)
    return MotionBound("joint", torch.as_tensor(coeff, dtype=dtype, device=device))


class SphereClearance:
    """Clearance constraints of a checker's robot: ``(M, dof) -> (M, C)`` metres, less the margin.

    Columns: each robot sphere's signed distance to the world minus its radius, then per
    self-collision block (:func:`self_pair_blocks`) the smallest surface gap of its pairs; all
    less the checker's margin and a small slack for rounding. A configuration is valid (under the
    checker, joint limits aside) exactly when every column is positive. With a stacked world,
    ``problem`` (M,) int64 says which world each configuration is checked against.
    """

    def __init__(self, checker) -> None:
        self.robot, self.world = checker.robot, checker.world
        self.margin = float(checker.margin) + _SLACK
        self.stacked = checker.world.batch_size is not None
        self.num_worlds = checker.world.batch_size or 1
        blocks = self_pair_blocks(self.robot, bool(checker.self_collision))
        device = self.robot.lower.device
        radii = self.robot.sphere_radii
        self.blocks = []
        for first, second in blocks:
            ua, ia = np.unique(first, return_inverse=True)
            ub, ib = np.unique(second, return_inverse=True)
            gap = torch.full((ua.shape[0], ub.shape[0]), float("inf"), dtype=radii.dtype)
            gap[torch.as_tensor(ia), torch.as_tensor(ib)] = 0.0
            ua_t, ub_t = torch.as_tensor(ua, device=device), torch.as_tensor(ub, device=device)
            offset = gap.to(device) + radii[ua_t][:, None] + radii[ub_t][None, :]
            self.blocks.append((ua_t, ub_t, offset))
        self.num_constraints = self.robot.num_spheres + len(self.blocks)
        self.evaluated = 0

    def __call__(self, q: torch.Tensor, problem: torch.Tensor | None = None) -> torch.Tensor:
        m = q.shape[0]
        self.evaluated += m
        out = torch.empty(m, self.num_constraints, dtype=q.dtype, device=q.device)
        if m == 0:
            return out
        with torch.no_grad():
            spheres = self.robot.spheres(q, check=False)  # (M, S, 4)
            centres = spheres[..., :3]
            s = spheres.shape[1]
            if self.world.is_empty:
                out[:, :s] = float("inf")
            elif not self.stacked:
                out[:, :s] = self.world.packed_distance(centres.reshape(1, -1, 3)).view(m, s)
            else:
                out[:, :s] = self._stacked_distance(centres, problem)
            out[:, :s] -= spheres[..., 3] + self.margin
            for i, (ua, ub, offset) in enumerate(self.blocks):
                d = torch.cdist(
                    centres[:, ua], centres[:, ub], compute_mode="donot_use_mm_for_euclid_dist"
                )
                out[:, s + i] = (d - offset).flatten(1).amin(1) - self.margin
        return out

    def _stacked_distance(self, centres: torch.Tensor, problem: torch.Tensor) -> torch.Tensor:
        """(M, S, 3) centres, each configuration in its world -> (M, S) distances."""
        m, s = centres.shape[:2]
        widx = problem[:, None].expand(m, s).reshape(-1)
        return self.world.indexed_distance(centres.reshape(-1, 3), widx).view(m, s)


Clearance = Callable[[torch.Tensor, "torch.Tensor | None"], torch.Tensor]


def _radius(d: torch.Tensor, bound: torch.Tensor) -> torch.Tensor:
    """Certified half-width in t: min over constraints of d / L (inf where L = 0); <= 0 when a
    constraint is violated."""
    r = torch.where(bound > 0, d / bound.clamp(min=1e-30), torch.where(d > 0, math.inf, -1.0))
    return r.amin(-1)


def certify_motions(
    space: ConfigSpace,
    clearance: Clearance,
    bound: MotionBound,
    q0: torch.Tensor,
    q1: torch.Tensor,
    *,
    d0: torch.Tensor | None = None,
    d1: torch.Tensor | None = None,
    problem: torch.Tensor | None = None,
    group: torch.Tensor | None = None,
    tolerance: float = 1e-3,
    max_rounds: int = 48,
    per_gap: int = 4,
    batch_size: int = 32768,
    deadline: float | None = None,
    stats: dict | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Certify motions q0[e] -> q1[e] collision-free (see the module docstring).

    Args:
        space: the space whose geodesics the motions follow (matching ``bound``).
        clearance: ``(M, dof), problem (M,) | None -> (M, C)`` constraint clearances.
        bound: the space's :class:`MotionBound`.
        q0, q1: (E, dof) endpoints.
        d0, d1: (E, C) clearances of the endpoints if known (computed otherwise).
        problem: (E,) int64 world of each motion (stacked worlds) or None.
        group: (E,) int64: a group is given up at its first blocked motion (its other motions
            stay undecided), as for the motions of one path; None = every motion on its own.
        tolerance: metres; a gap whose sweep bound is below it, between two states that clear
            less than it, rejects its motion.
        max_rounds: rounds of clearance evaluations; motions still open after them are
            rejected.
        per_gap: most new states per gap and round.
        batch_size: most configurations per clearance call.
        deadline: ``time.perf_counter()`` value after which ``BudgetExceeded`` is raised.
        stats: if given, ``stats["states"]`` grows by the clearance evaluations.

    Returns:
        valid (E,) bool (certified) and decided (E,) bool (certified, or blocked / rejected);
        without ``group`` every motion is decided.
    """
    from torchplan.planners.local import BudgetExceeded

    e_count, device, dtype = q0.shape[0], q0.device, q0.dtype
    bad = torch.zeros(e_count, dtype=torch.bool, device=device)
    cut = torch.zeros(e_count, dtype=torch.bool, device=device)  # given up with their group
    if e_count == 0:
        return bad.clone(), bad.clone()
    lip = bound(space, q0, q1)  # (E, C)
    sweep = lip.amax(-1)  # (E,) the fastest constraint's change over the motion
    evaluated = 0

    def evaluate(q, e):
        nonlocal evaluated
        parts = []
        for s in range(0, q.shape[0], batch_size):
            if deadline is not None and time.perf_counter() > deadline:
                raise BudgetExceeded
            pe = e[s : s + batch_size]
            parts.append(clearance(q[s : s + batch_size], None if problem is None else problem[pe]))
        evaluated += q.shape[0]
        return torch.cat(parts) if parts else q.new_zeros(0, bound.num_constraints)

    edges = torch.arange(e_count, device=device)
    if d0 is None or d1 is None:
        ends = evaluate(torch.cat([q0, q1]), torch.cat([edges, edges]))
        d0, d1 = ends[:e_count], ends[e_count:]
    r0, r1 = _radius(d0, lip), _radius(d1, lip)
    bad |= (r0 <= 0) | (r1 <= 0)
    alive = None
    if group is not None:
        alive = torch.ones(int(group.max()) + 1, dtype=torch.bool, device=device)
        alive[group[bad]] = False
    # open intervals [ta, tb] of motion ie with certified half-widths ra, rb at their ends
    ie, ta, tb = edges, torch.zeros(e_count, dtype=dtype, device=device), None
    tb = torch.ones(e_count, dtype=dtype, device=device)
    ra, rb = r0, r1
    rounds = 0
    while True:
        covered = ra + rb >= tb - ta
        gap = tb - ta - ra - rb
        # too close to call: a tiny gap between two states that both clear less than the
        # tolerance (a tiny gap beside a well-cleared state is covered by one more state)
        near = torch.maximum(ra, rb) * sweep[ie] < tolerance
        too_close = ~covered & (gap * sweep[ie] < tolerance) & near
        bad[ie[too_close]] = True
        drop = covered | bad[ie]
        if alive is not None:
            alive[group[ie[too_close]]] = False
            dead = ~alive[group[ie]]
            cut[ie[dead & ~drop]] = True
            drop |= dead
        keep = ~drop
        ie, ta, tb, ra, rb, gap = ie[keep], ta[keep], tb[keep], ra[keep], rb[keep], gap[keep]
        if ie.numel() == 0:
            break
        if rounds >= max_rounds:
            bad[ie] = True
            if alive is not None:
                alive[group[ie]] = False
            break
        rounds += 1
        # new states spread over each gap, about two expected half-widths apart
        guess = (0.5 * (ra + rb)).clamp(min=1e-12)
        n = torch.ceil(gap / (2.0 * guess)).clamp(1, per_gap).to(torch.int64)
        total = int(n.sum())
        owner, k = segments(n, total)
        first = torch.cumsum(n, 0) - n  # each gap's first new state
        t = ta[owner] + ra[owner] + gap[owner] * (k.to(dtype) + 0.5) / n[owner].to(dtype)
        e_new = ie[owner]
        states = space.interpolate(q0[e_new], q1[e_new], t)
        r_new = _radius(evaluate(states, e_new), lip[e_new])
        hit = r_new <= 0
        bad[e_new[hit]] = True
        if alive is not None:
            alive[group[e_new[hit]]] = False
        # each interval becomes n + 1: (ta, t_0), (t_0, t_1), ..., (t_{n-1}, tb)
        pieces = total + ie.numel()
        parent, j = segments(n + 1, pieces)  # j: 0..n within the parent
        lo_idx = first[parent] + j - 1  # new state before the piece (-1: the parent's start)
        hi_idx = first[parent] + j  # new state after it (n: the parent's end)
        is_first, is_last = j == 0, j == n[parent]
        t_lo = torch.where(is_first, ta[parent], t[lo_idx.clamp(min=0, max=total - 1)])
        r_lo = torch.where(is_first, ra[parent], r_new[lo_idx.clamp(min=0, max=total - 1)])
        t_hi = torch.where(is_last, tb[parent], t[hi_idx.clamp(max=total - 1)])
        r_hi = torch.where(is_last, rb[parent], r_new[hi_idx.clamp(max=total - 1)])
        ie, ta, tb, ra, rb = ie[parent], t_lo, t_hi, r_lo, r_hi
    if stats is not None:
        stats["states"] = stats.get("states", 0) + evaluated
        stats["certify_rounds"] = max(stats.get("certify_rounds", 0), rounds)
    valid = ~bad & ~cut
    return valid, valid | bad


def world_lipschitz(world) -> float:
    """A Lipschitz constant of ``world._distance`` in the query point (>= 1).

    Primitives give exact signed distances (1-Lipschitz). A baked distance grid is looked up
    trilinearly: inside it each partial derivative is a blend of the node differences along
    that axis, so the gradient is at most ``g = (Σ_a (max |Δ_a v| / h)²)^½``; outside, the
    fallback ``d(c) - e`` moves at most ``g`` along the grid face and 1 across it, so
    ``(g² + 1)^½`` bounds both (and the minimum with the primitives).
    """
    field = getattr(world, "_field", None)
    if field is None:
        return 1.0
    values = field["values"].detach().to("cpu", torch.float64)
    dims = field["dims"].detach().cpu().tolist()
    spacing = field["spacing"].detach().to("cpu", torch.float64).tolist()
    worst = 0.0
    for p, (dx, dy, dz) in enumerate(dims):  # setup only: one pass per stacked world
        v = values[p, :dx, :dy, :dz]
        g = [
            float(v.diff(dim=a).abs().max()) / spacing[p] if v.shape[a] > 1 else 0.0
            for a in range(3)
        ]
        worst = max(worst, math.sqrt(sum(x * x for x in g)))
    return max(1.0, math.sqrt(worst * worst + 1.0))


class MotionCertifier:
    """Certifies a checker's motions collision-free in a space (see the module docstring).

    ``MotionCertifier.for_checker(checker, space)`` returns None when the checker's robot and
    the space admit no :func:`motion_bound`. Calling it on (E, dof) endpoints returns
    :func:`certify_motions`' (valid, decided) pair. A certified motion clears the world and
    its self-collision pairs by more than the checker's margin at every point of the motion, up
    to float rounding absorbed by a slack of 10 µm.

    Args:
        tolerance: metres; only motions passing within this of contact (beyond the margin)
            can be rejected without a collision found.
        max_rounds: refinement rounds before an undecided motion is rejected.
    """

    def __init__(
        self, checker, space: ConfigSpace, *, tolerance: float = 1e-3, max_rounds: int = 48
    ) -> None:
        bound = motion_bound(checker.robot, space, self_collision=bool(checker.self_collision))
        if bound is None:
            raise InputError("MotionCertifier: no motion bound for this robot and space")
        self.clearance = SphereClearance(checker)
        s = checker.robot.num_spheres
        if bound.num_constraints != self.clearance.num_constraints:
            raise InputError(
                f"MotionCertifier: {bound.num_constraints} bounded constraints but "
                f"{self.clearance.num_constraints} clearances"
            )
        factor = torch.ones(bound.num_constraints, dtype=torch.float64)
        factor[:s] = world_lipschitz(checker.world)
        self.bound = bound.scaled(factor)
        self.space, self.tolerance, self.max_rounds = space, float(tolerance), int(max_rounds)

    @classmethod
    def for_checker(cls, checker, space: ConfigSpace, **kw) -> MotionCertifier | None:
        """The certifier of ``checker`` in ``space``, or None when it cannot be built."""
        needed = ("robot", "world", "margin", "self_collision")
        if not all(hasattr(checker, a) for a in needed):
            return None
        try:
            if motion_bound(checker.robot, space, self_collision=False) is None:
                return None
            return cls(checker, space, **kw)
        except (ValueError, AttributeError, KeyError):
            return None

    def __call__(
        self,
        q0: torch.Tensor,
        q1: torch.Tensor,
        *,
        problem: torch.Tensor | None = None,
        group: torch.Tensor | None = None,
        batch_size: int = 32768,
        deadline: float | None = None,
        stats: dict | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return certify_motions(
            self.space,
            self.clearance,
            self.bound,
            q0,
            q1,
            problem=problem,
            group=group,
            tolerance=self.tolerance,
            max_rounds=self.max_rounds,
            batch_size=batch_size,
            deadline=deadline,
            stats=stats,
        )
