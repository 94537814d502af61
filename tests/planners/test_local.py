"""Local planning: batched motion checks against a direct oracle, densifying, shortcutting."""

from __future__ import annotations

import math

import pytest
import torch

from torchplan.planners import (
    BoxSpace,
    SE3Space,
    check_motions,
    interpolate_path,
    path_cost,
    shortcut_paths,
)

from .problems import discs_validity, random_discs, unit_square


def _oracle(space, valid, q0, q1, resolution):
    """Every motion checked state by state, at exactly the steps check_motions uses."""
    out = []
    for a, b in zip(q0, q1):
        n = max(1, math.ceil(float(space.distance(a, b)) / resolution))
        t = torch.arange(1, n, dtype=a.dtype) / n
        states = space.interpolate(a.expand(len(t), -1), b.expand(len(t), -1), t)
        out.append(bool(valid(states).all()) if len(t) else True)
    return torch.tensor(out)


def test_check_motions_matches_the_state_by_state_oracle():
    centres, radii = random_discs(30, seed=1)
    valid = discs_validity(centres, radii)
    space = unit_square()
    g = torch.Generator().manual_seed(0)
    q0, q1 = torch.rand(300, 2, generator=g), torch.rand(300, 2, generator=g)
    expect = _oracle(space, lambda q: valid(q), q0, q1, 0.01)
    calls = []

    def counted(q, problem):
        calls.append(q.shape[0])
        return valid(q)

    stats = {}
    got = check_motions(space, counted, q0, q1, 0.01, batch_size=500, stats=stats)
    assert torch.equal(got, expect)
    assert 0 < (~expect).sum() < 300  # the test sees both outcomes
    assert max(calls) <= 500
    # coarse-to-fine order: blocked motions are dropped early, so fewer states than all of them
    total = sum(max(1, math.ceil(float(space.distance(a, b)) / 0.01)) - 1 for a, b in zip(q0, q1))
    assert stats["states"] < total


def test_check_motions_on_se3_and_continuous_joints():
    space = BoxSpace([-1.0, 0.0], [1.0, 1.0], continuous=[False, True])
    valid = lambda q: q[:, 1].abs() > 0.5  # noqa: E731  the wrap-around side is free
    q0 = torch.tensor([[0.0, 3.0], [0.0, 0.6]])
    q1 = torch.tensor([[0.0, -3.0], [0.0, -0.6]])
    ok = check_motions(space, lambda q, p: valid(q), q0, q1, 0.01)
    assert ok.tolist() == [True, False]  # through ±π is free, through 0 is not
    se3 = SE3Space([0, 0, 0], [1, 1, 1], rotation_weight=1.0)
    a = torch.tensor([[0.5, 0.5, 0.5, 3.0, 0.0, 0.0]])
    b = torch.tensor([[0.5, 0.5, 0.5, -3.0, 0.0, 0.0]])
    yaw_free = lambda q, p: q[:, 3].abs() > 2.5  # noqa: E731
    assert check_motions(se3, yaw_free, a, b, 0.01).tolist() == [True]


def test_interpolate_path_keeps_waypoints_and_spacing():
    space = unit_square()
    path = torch.tensor(
        [
            [[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.5, 0.5]],
            [[0.1, 0.1], [0.9, 0.9], [0.9, 0.9], [0.9, 0.9]],
        ]
    )
    lengths = torch.tensor([3, 2])
    dense, n = interpolate_path(space, path, lengths, 0.03)
    for q in range(2):
        row = dense[q, : int(n[q])]
        assert torch.allclose(row[0], path[q, 0]) and torch.allclose(
            row[-1], path[q, int(lengths[q]) - 1]
        )
        steps = space.distance(row[:-1], row[1:])
        assert float(steps.max()) <= 0.03 + 1e-6
        assert float(steps.sum()) == pytest.approx(
            float(path_cost(space, path[q : q + 1], lengths[q : q + 1])), rel=1e-5
        )
        assert torch.allclose(dense[q, int(n[q]) :], row[-1].expand(dense.shape[1] - int(n[q]), -1))


def test_shortcut_paths_shorten_and_stay_valid():
    centres, radii = random_discs(20, seed=2)
    margin = 0.0025
    plan_valid = discs_validity(centres, radii, margin=margin)
    true_valid = discs_validity(centres, radii)
    space = unit_square()
    # a valid zig-zag: many small steps around the free corners
    g = torch.Generator().manual_seed(3)
    paths = []
    for _ in range(4):
        pts = [torch.tensor([0.05, 0.05])]
        while len(pts) < 40:
            cand = (pts[-1] + (torch.rand(2, generator=g) - 0.3) * 0.1).clamp(0, 1)
            seg = space.interpolate(
                pts[-1].expand(50, 2), cand.expand(50, 2), torch.linspace(0, 1, 50)
            )
            if bool(plan_valid(seg).all()):
                pts.append(cand)
        paths.append(torch.stack(pts))
    path = torch.stack(paths)
    lengths = torch.full((4,), 40)
    before = path_cost(space, path, lengths)
    short, n = shortcut_paths(
        space, lambda q, p: plan_valid(q), path, lengths, 0.005, rounds=20, attempts=16
    )
    after = path_cost(space, short, n)
    assert bool((after < before).all())
    for q in range(4):
        row = short[q, : int(n[q])]
        assert torch.equal(row[0], path[q, 0]) and torch.allclose(row[-1], path[q, -1])
        dense, m = interpolate_path(space, row[None], n[q : q + 1], 0.001)
        assert bool(true_valid(dense[0, : int(m[0])]).all())
    # deterministic for a seed
    again, n2 = shortcut_paths(
        space, lambda q, p: plan_valid(q), path, lengths, 0.005, rounds=20, attempts=16
    )
    assert torch.equal(again, short) and torch.equal(n2, n)
