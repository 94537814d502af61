"""Certified local planning: motions proven collision-free from clearances and motion bounds.

Checking a motion at states a fixed step apart can miss an obstacle between two of them. Here a
motion is *certified* instead, from two facts about a sphere robot:

- **how far its spheres can move.** Along a straight joint-space motion ``q0 + t Δq`` a sphere
  centre moves at most ``t Σ_j |Δq_j| C_js``, where ``C_js`` bounds the distance of sphere s from
  the axis of joint j over every configuration of the joints between them (1 for a prismatic
  joint). ``Robot.sphere_lever_arms`` computes the ``C`` once from the robot's kinematic tree:
  going up from the sphere's link it keeps a ball that holds every position the centre can take
  in the current link's frame (a revolute joint below turns the ball's centre onto its axis and
  widens the ball by the distance it had from it), and the distance of that ball to joint j's
  axis is ``C_js``; :func:`motion_bound` sums them per dof. For a self-collision pair only the
  joints that move one sphere and not the other change their distance (a common ancestor moves
  both rigidly), so a pair gets its own bound.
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
import weakref
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import torch

from torchplan._rotations import euler_to_quaternion, quat_wxyz_angle
from torchplan._segments import segments
from torchplan.errors import BudgetExceeded, InputError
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
_FAR = 1e30  # the clearance (m) of a sphere in an empty world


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
        delta = space.delta(q0, q1).abs()
        return delta @ coeff


# per robot (weakly held): what its motion bounds and clearance blocks are made of, which
# depends on the robot alone and so is shared by every planner built for it
_PER_ROBOT: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _robot_cache(robot) -> dict:
    try:
        return _PER_ROBOT.setdefault(robot, {})
    except TypeError:  # not weakly referable: nothing is kept
        return {}


def self_pair_blocks(robot, self_collision: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
    """The robot's self-collision pairs grouped by link pair: a list of (first, second) sphere
    index arrays, one per link pair (the clearance constraints after the spheres)."""
    cache = _robot_cache(robot)
    key = ("blocks", bool(self_collision))
    if key not in cache:
        cache[key] = _self_pair_blocks(robot, self_collision)
    return cache[key]


def _self_pair_blocks(robot, self_collision: bool) -> list[tuple[np.ndarray, np.ndarray]]:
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
    if not callable(getattr(robot, "sphere_lever_arms", None)):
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
    cache = _robot_cache(robot)
    key = ("joint_bound", bool(self_collision))
    if key not in cache:
        cache[key] = _joint_coeff(robot, self_collision)
    return MotionBound("joint", torch.as_tensor(cache[key], dtype=dtype, device=device))


def _joint_coeff(robot, self_collision: bool) -> np.ndarray:
    """(dof, C) float64 joint-space bound coefficients of :func:`motion_bound`."""
    contrib, link_dof, moving = robot.sphere_lever_arms()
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
    return coeff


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
                # finite: a non-finite clearance counts as a collision
                out[:, :s] = min(_FAR, torch.finfo(q.dtype).max / 16)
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
    """Certified half-width in t: min over constraints of d / L (inf where L = 0); -1 when a
    constraint is violated or a clearance or bound is not a finite number (NaN and inf are
    never free)."""
    fine = (d > 0) & torch.isfinite(d) & (bound >= 0) & torch.isfinite(bound)
    r = torch.where(bound > 0, d / bound.clamp(min=1e-30), math.inf)
    return torch.where(fine, r, -1.0).amin(-1)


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
    num_groups: int | None = None,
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
        num_groups: a bound on ``group``'s values (max + 1) if known (else one host read).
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
    e_count, device = q0.shape[0], q0.device
    if e_count == 0:
        empty = torch.zeros(0, dtype=torch.bool, device=device)
        return empty, empty.clone()
    evaluate = _Evaluations(clearance, problem, bound.num_constraints, batch_size, deadline)
    if group is not None and num_groups is None:
        num_groups = int(group.max()) + 1
    cover = _Cover(space, bound, q0, q1, group, num_groups, tolerance, per_gap, evaluate)
    edges = torch.arange(e_count, device=device)
    if d0 is None or d1 is None:
        ends = evaluate(torch.cat([q0, q1]), torch.cat([edges, edges]))
        d0, d1 = ends[:e_count], ends[e_count:]
    gaps = cover.start(d0, d1)
    rounds = 0
    while True:  # one host read per round: how many gaps stay open, how many states they get
        keep, width, n = cover.settle(gaps)
        count, total = torch.stack([keep.sum(), n.sum()]).tolist()
        if count == 0:
            break
        sel = torch.nonzero_static(keep, size=count).squeeze(1)
        gaps = _Gaps(*(g[sel] for g in gaps))
        if rounds >= max_rounds:
            cover.reject(gaps.motion)
            break
        rounds += 1
        gaps = cover.refine(gaps, width[sel], n[sel], total)
    if stats is not None:
        stats["states"] = stats.get("states", 0) + evaluate.count
        stats["certify_rounds"] = max(stats.get("certify_rounds", 0), rounds)
    valid = ~cover.bad & ~cover.cut
    return valid, valid | cover.bad


class _Evaluations:
    """Clearances of states (M, dof) of motions e (M,), in calls of at most ``batch_size``,
    counted; raises ``BudgetExceeded`` once ``deadline`` has passed."""

    def __init__(self, clearance, problem, num_constraints: int, batch_size: int, deadline):
        self.clearance, self.problem = clearance, problem
        self.num_constraints, self.batch_size, self.deadline = num_constraints, batch_size, deadline
        self.count = 0

    def __call__(self, q: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        parts, size = [], self.batch_size
        for s in range(0, q.shape[0], size):
            if self.deadline is not None and time.perf_counter() > self.deadline:
                raise BudgetExceeded
            pe = e[s : s + size]
            parts.append(
                self.clearance(q[s : s + size], None if self.problem is None else self.problem[pe])
            )
        self.count += q.shape[0]
        return torch.cat(parts) if parts else q.new_zeros(0, self.num_constraints)


class _Gaps(NamedTuple):
    """Uncovered intervals ``[ta, tb]`` of motions ``motion`` (G,), with the certified
    half-widths ``ra``, ``rb`` of the states at their ends."""

    motion: torch.Tensor
    ta: torch.Tensor
    tb: torch.Tensor
    ra: torch.Tensor
    rb: torch.Tensor


class _Cover:
    """The state of :func:`certify_motions`: which motions are blocked (``bad``) or given up
    with their group (``cut``), and how the uncovered gaps are settled and refined.

    The flags carry a spare last slot: the writes that must not land anywhere go there, so no
    mask has to be compacted (no host read)."""

    def __init__(
        self, space, bound, q0, q1, group, num_groups, tolerance: float, per_gap: int, evaluate
    ):
        e_count, device = q0.shape[0], q0.device
        self.space, self.q0, self.q1, self.group = space, q0, q1, group
        self.tolerance, self.per_gap, self.evaluate = tolerance, per_gap, evaluate
        self.lip = bound(space, q0, q1)  # (E, C)
        self.sweep = self.lip.amax(-1)  # (E,) the fastest constraint's change over the motion
        self.bad_slots = torch.zeros(e_count + 1, dtype=torch.bool, device=device)
        self.cut_slots = torch.zeros(e_count + 1, dtype=torch.bool, device=device)
        self.bad, self.cut = self.bad_slots[:e_count], self.cut_slots[:e_count]
        self.alive = None  # per group: no motion of it blocked yet
        if group is not None:
            self.alive_slots = torch.ones(num_groups + 1, dtype=torch.bool, device=device)
            self.alive = self.alive_slots[:num_groups]

    def _block(self, motion: torch.Tensor, hit: torch.Tensor) -> None:
        """Mark the motions ``motion[hit]`` blocked, and their groups given up."""
        self.bad_slots[torch.where(hit, motion, self.bad.shape[0])] = True
        if self.alive is not None:
            self.alive_slots[torch.where(hit, self.group[motion], self.alive.shape[0])] = False

    def start(self, d0: torch.Tensor, d1: torch.Tensor) -> _Gaps:
        """Every motion's whole interval [0, 1], from its endpoints' clearances (E, C)."""
        e_count, device, dtype = d0.shape[0], self.q0.device, self.q0.dtype
        r0, r1 = _radius(d0, self.lip), _radius(d1, self.lip)
        edges = torch.arange(e_count, device=device)
        self._block(edges, ~(r0 > 0) | ~(r1 > 0))
        zeros = torch.zeros(e_count, dtype=dtype, device=device)
        ones = torch.ones(e_count, dtype=dtype, device=device)
        return _Gaps(edges, zeros, ones, r0, r1)

    def reject(self, motions: torch.Tensor) -> None:
        self.bad[motions] = True
        if self.alive is not None:
            self.alive[self.group[motions]] = False

    def settle(self, gaps: _Gaps) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mark the covered gaps and those of decided motions dropped; reject the gaps too
        close to call. Returns (G,) which gaps stay open, the width each leaves uncovered and
        the states :meth:`refine` spreads over it (0 for the dropped)."""
        ie, ta, tb, ra, rb = gaps
        covered = ra + rb >= tb - ta
        width = tb - ta - ra - rb
        # too close to call: a tiny gap between two states that both clear less than the
        # tolerance (a tiny gap beside a well-cleared state is covered by one more state)
        near = torch.maximum(ra, rb) * self.sweep[ie] < self.tolerance
        too_close = ~covered & (width * self.sweep[ie] < self.tolerance) & near
        self._block(ie, too_close)
        drop = covered | self.bad[ie]
        if self.alive is not None:
            dead = ~self.alive[self.group[ie]]
            self.cut_slots[torch.where(dead & ~drop, ie, self.cut.shape[0])] = True
            drop |= dead
        keep = ~drop
        guess = (0.5 * (ra + rb)).clamp(min=1e-12)
        n = torch.ceil(width / (2.0 * guess)).clamp(1, self.per_gap).to(torch.int64)
        return keep, width, torch.where(keep, n, 0)

    def refine(self, gaps: _Gaps, width: torch.Tensor, n: torch.Tensor, total: int) -> _Gaps:
        """Evaluate ``n`` new states spread over each gap (``total`` in all), about two expected
        half-widths apart; each gap becomes the n + 1 pieces between them: (ta, t_0), ...,
        (t_{n-1}, tb)."""
        ie, ta, tb, ra, rb = gaps
        dtype = ta.dtype
        owner, k = segments(n, total)
        first = torch.cumsum(n, 0) - n  # each gap's first new state
        t = ta[owner] + ra[owner] + width[owner] * (k.to(dtype) + 0.5) / n[owner].to(dtype)
        e_new = ie[owner]
        states = self.space.interpolate(self.q0[e_new], self.q1[e_new], t)
        r_new = _radius(self.evaluate(states, e_new), self.lip[e_new])
        self._block(e_new, ~(r_new > 0))
        pieces = total + ie.numel()
        parent, j = segments(n + 1, pieces)  # j: 0..n within the parent
        lo_idx = first[parent] + j - 1  # new state before the piece (-1: the parent's start)
        hi_idx = first[parent] + j  # new state after it (n: the parent's end)
        is_first, is_last = j == 0, j == n[parent]
        t_lo = torch.where(is_first, ta[parent], t[lo_idx.clamp(min=0, max=total - 1)])
        r_lo = torch.where(is_first, ra[parent], r_new[lo_idx.clamp(min=0, max=total - 1)])
        t_hi = torch.where(is_last, tb[parent], t[hi_idx.clamp(max=total - 1)])
        r_hi = torch.where(is_last, rb[parent], r_new[hi_idx.clamp(max=total - 1)])
        return _Gaps(ie[parent], t_lo, t_hi, r_lo, r_hi)


def world_lipschitz(world) -> float:
    """A Lipschitz constant (>= 1) of the world's signed distance in the query point:
    ``world.distance_lipschitz()`` for a :class:`~torchplan.World`, 1 for exact distances."""
    bound = getattr(world, "distance_lipschitz", None)
    return 1.0 if bound is None else float(bound())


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
        num_groups: int | None = None,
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
            num_groups=num_groups,
            tolerance=self.tolerance,
            max_rounds=self.max_rounds,
            batch_size=batch_size,
            deadline=deadline,
            stats=stats,
        )
