"""In the planners, NaN and inf mean blocked: a clearance, bound, distance or configuration that
is not a finite number never lets a motion or a path through."""

from __future__ import annotations

import math

import torch

from torchplan.planners import PRM, BoxSpace, PlanStatus, PRMConfig, check_motions
from torchplan.planners.certify import MotionBound, certify_motions

SPACE = BoxSpace([0.0, 0.0], [1.0, 1.0], resolution=0.01)


def _bound() -> MotionBound:
    return MotionBound("joint", torch.ones(2, 1))  # one constraint moving at 1 m per unit of q


def _motions():
    q0 = torch.tensor([[0.1, 0.5], [0.1, 0.2], [0.1, 0.8]])
    q1 = torch.tensor([[0.9, 0.5], [0.3, 0.2], [0.9, 0.8]])
    return q0, q1


def test_a_nan_clearance_is_never_certified():
    """A clearance that is NaN inside 0.45 < x < 0.55 (say, geometry at 1e39 cast to float32):
    motions crossing that band are not certified; the others still are."""

    def clearance(q, problem=None):
        band = (q[:, 0] - 0.5).abs() < 0.05
        return torch.where(band, float("nan"), 0.05)[:, None]

    q0, q1 = _motions()
    valid, decided = certify_motions(SPACE, clearance, _bound(), q0, q1)
    assert valid.tolist() == [False, True, False] and bool(decided.all())


def test_an_infinite_or_nan_bound_is_never_certified():
    def clearance(q, problem=None):
        return torch.full((q.shape[0], 1), 0.5)

    q0, q1 = _motions()
    for value in (float("nan"), float("inf")):
        bound = MotionBound("joint", torch.tensor([[value], [1.0]]))
        valid, _ = certify_motions(SPACE, clearance, bound, q0, q1)
        assert not bool(valid.any())
    ok, _ = certify_motions(SPACE, clearance, _bound(), q0, q1)
    assert bool(ok.all())  # the finite bound certifies them


def test_an_infinite_clearance_is_a_collision():
    def clearance(q, problem=None):
        return torch.where(q[:, 0] > 0.5, math.inf, 0.05)[:, None]

    q0, q1 = _motions()
    valid, _ = certify_motions(SPACE, clearance, _bound(), q0, q1)
    assert valid.tolist() == [False, True, False]


class _Holey(BoxSpace):
    """A box whose metric or interpolation breaks down (NaN) across the band 0.45 < x < 0.55."""

    def __init__(self, broken: str):
        super().__init__([0.0, 0.0], [1.0, 1.0], resolution=0.01)
        self.broken = broken

    def interpolate(self, a, b, t):
        q = super().interpolate(a, b, t)
        if self.broken != "interpolate":
            return q
        band = (q[..., 0] - 0.5).abs() < 0.05
        return torch.where(band[..., None], float("nan"), q)

    def distance(self, a, b):
        d = super().distance(a, b)
        if self.broken != "distance":
            return d
        crossing = (a[..., 0] - 0.5) * (b[..., 0] - 0.5) < 0
        return torch.where(crossing, float("nan"), d)


def _naive_wall(q):
    """A wall at 0.45 < x < 0.55 written as ``not inside``: it calls NaN states free."""
    return ~((q[..., 0] - 0.5).abs() < 0.05)


def test_motions_of_non_finite_length_or_states_are_blocked():
    q0, q1 = _motions()
    for broken in ("distance", "interpolate"):
        ok = check_motions(_Holey(broken), lambda q, p: _naive_wall(q), q0, q1, 0.01)
        assert ok.tolist() == [False, True, False], broken
    huge = check_motions(SPACE, lambda q, p: _naive_wall(q), q0[1:2], q1[1:2], 1e-9)
    assert huge.tolist() == [False]  # more steps than can be checked: blocked, not free


def test_a_validity_function_fooled_by_nan_never_yields_a_path_through_it():
    """The planner calls no non-finite configuration valid, whatever the function says."""
    start, goal = torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.5])
    for lazy in (True, False):
        config = PRMConfig(
            knn="exact", num_samples=400, max_samples=800, seed=0, time_limit=None, lazy=lazy
        )
        r = PRM(_naive_wall, config, space=_Holey("interpolate")).plan(start, goal)
        assert r.status.item() == PlanStatus.NOT_CONNECTED
