"""Property tests of the planners' public entry points: whatever the input, either an InputError
that names the argument, or an answer that agrees with the oracle (Dijkstra for graph search, a
dense re-check for paths); never another exception, a NaN, a hang or a path through a wall."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from torchplan.errors import InputError  # noqa: E402
from torchplan.planners import (  # noqa: E402
    PRM,
    BoxSpace,
    GraphSearch,
    PRMConfig,
    SE3Space,
    check_motions,
    extract_paths,
    graph_from_edges,
    interpolate_path,
    path_cost,
    shortcut_paths,
    shortest_paths,
)

SETTINGS = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)

WILD = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=4),
    st.lists(st.integers(-3, 3), max_size=3),
    st.just(torch.tensor(3)),
)


# --- graph search against Dijkstra -------------------------------------------------------------


@st.composite
def graphs(draw):
    v = draw(st.integers(1, 18))
    e = draw(st.integers(0, 3 * v))
    u = draw(st.lists(st.integers(0, v - 1), min_size=e, max_size=e))
    w_ = draw(st.lists(st.integers(0, v - 1), min_size=e, max_size=e))
    weight = draw(
        st.lists(st.one_of(st.floats(0.01, 5.0), st.just(math.inf)), min_size=e, max_size=e)
    )
    rows = draw(st.integers(1, 3))
    sources = draw(
        st.lists(
            st.lists(st.integers(-1, v - 1), min_size=1, max_size=3), min_size=rows, max_size=rows
        )
    )
    width = max(len(s) for s in sources)
    src = torch.full((rows, width), -1, dtype=torch.int64)
    cost = torch.zeros(rows, width, dtype=torch.float64)
    for r, s in enumerate(sources):
        src[r, : len(s)] = torch.tensor(s)
        cost[r, : len(s)] = torch.tensor(
            draw(st.lists(st.floats(0, 3), min_size=len(s), max_size=len(s)))
        )
    return (
        v,
        torch.tensor(u, dtype=torch.int64),
        torch.tensor(w_, dtype=torch.int64),
        torch.tensor(weight, dtype=torch.float64),
        src,
        cost,
    )


def _dijkstra(v, u, w_, weight, src, cost):
    """(R, V) distances: scipy's Dijkstra from a super source joined to each row's sources."""
    pytest.importorskip("scipy")
    from scipy.sparse.csgraph import dijkstra

    out = np.full((src.shape[0], v), np.inf)
    for r in range(src.shape[0]):
        dense = np.full((v + 1, v + 1), np.inf)  # inf: no edge; the shortest of parallel edges
        np.minimum.at(dense, (u.numpy(), w_.numpy()), weight.numpy())
        np.minimum.at(dense, (w_.numpy(), u.numpy()), weight.numpy())
        keep = src[r].numpy() >= 0
        # start costs as edges from the super source, 1 more (a zero would be no edge)
        at = (np.full(keep.sum(), v), src[r].numpy()[keep])
        np.minimum.at(dense, at, cost[r].numpy()[keep] + 1.0)
        out[r] = dijkstra(dense, directed=True, indices=v)[:v] - 1.0
    return torch.from_numpy(out)


def _same(dist, expect):
    finite = torch.isfinite(expect)
    return torch.equal(torch.isfinite(dist), finite) and torch.allclose(
        dist[finite], expect[finite]
    )


@SETTINGS
@given(graphs(), st.sampled_from(["frontier", "dense"]), st.sampled_from([None, 0.5, 3.0]))
def test_shortest_paths_match_dijkstra(case, mode, delta):
    v, u, w_, weight, src, cost = case
    g = graph_from_edges(v, u, w_, weight)
    res = shortest_paths(g, src, cost, mode=mode, delta=delta if mode == "frontier" else None)
    expect = _dijkstra(v, u, w_, weight, src, cost)
    assert not bool(torch.isnan(res.dist).any()) and _same(res.dist, expect)
    # every reached vertex's path, followed back, costs its distance
    rows, ends = torch.nonzero(torch.isfinite(res.dist), as_tuple=True)
    if rows.numel():
        verts, entries, _ = extract_paths(g, res.pred, rows, ends)
        hop = torch.where(entries >= 0, g.weight[entries.clamp(min=0)], 0.0).sum(1)
        first = verts[:, 0]
        start = torch.full_like(hop, math.inf)
        for i in range(rows.numel()):
            at = (src[rows[i]] == first[i]) & (src[rows[i]] >= 0)
            start[i] = cost[rows[i]][at].min()
        assert torch.allclose(start + hop, res.dist[rows, ends])


@SETTINGS
@given(graphs(), st.data())
def test_a_repaired_search_matches_dijkstra_on_the_cut_graph(case, data):
    v, u, w_, weight, src, cost = case
    g = graph_from_edges(v, u, w_, weight.clone())
    search = GraphSearch(g, src, cost)
    search.run()
    cut = data.draw(st.lists(st.integers(0, max(u.shape[0] - 1, 0)), max_size=4, unique=True))
    cut = [c for c in cut if c < u.shape[0]]
    blocked = torch.nonzero(torch.isin(g.edge_id, torch.tensor(cut, dtype=torch.int64))).squeeze(1)
    search.update(blocked)
    res = search.run()
    weight2 = weight.clone()
    weight2[cut] = math.inf
    assert _same(res.dist, _dijkstra(v, u, w_, weight2, src, cost))


@SETTINGS
@given(st.integers(-3, 6), WILD, WILD, st.sampled_from(["sources", "cost", "graph", "mode"]))
def test_search_arguments_raise_naming_them_or_answer(count, value, other, which):
    g = graph_from_edges(4, torch.tensor([0, 1, 2]), torch.tensor([1, 2, 3]), torch.ones(3))
    sources, cost, graph, mode = torch.tensor([[0]]), None, g, "auto"
    name = which
    if which == "sources":
        sources = torch.tensor([[count]]) if value is None else value
    elif which == "cost":
        cost = torch.tensor([[float(count) if other is None else math.nan]])
        name = "source_cost"
    elif which == "graph":
        graph = (
            g._replace(weight=torch.tensor([1.0, -1.0, float(count)])) if value is None else value
        )
    else:
        mode = value
    try:
        res = shortest_paths(graph, sources, cost, mode=mode)
    except InputError as exc:
        assert name in str(exc)
        return
    assert not bool(torch.isnan(res.dist).any())


@SETTINGS
@given(st.integers(-2, 6), st.lists(st.integers(-3, 7), min_size=1, max_size=4), WILD)
def test_graph_from_edges_raises_or_builds(v, ends, weight):
    u = torch.tensor(ends, dtype=torch.int64)
    w = torch.ones(u.shape[0]) if weight is None else weight
    try:
        g = graph_from_edges(v, u, u.flip(0), w)
    except InputError as exc:
        assert any(a in str(exc) for a in ("num_vertices", "(u)", "(v)", "weight"))
        return
    assert g.num_vertices == v and g.num_entries == 2 * u.shape[0]


# --- settings and spaces -------------------------------------------------------------------


FIELDS = [f for f in PRMConfig.__dataclass_fields__]


@SETTINGS
@given(st.sampled_from(FIELDS), WILD)
def test_config_fields_raise_naming_them_or_hold_the_value(field, value):
    try:
        cfg = PRMConfig(**{field: value})
    except InputError as exc:
        assert f"PRMConfig({field})" in str(exc)
        return
    assert getattr(cfg, field) is value or getattr(cfg, field) == value


@SETTINGS
@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=3),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=3),
    st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
)
def test_spaces_raise_or_are_finite(lower, upper, resolution):
    for make, name in ((BoxSpace, "BoxSpace"), (SE3Space, "SE3Space")):
        try:
            space = make(lower, upper, resolution=resolution)
        except InputError as exc:
            assert name in str(exc)
            continue
        assert math.isfinite(space.extent) and 0 < space.resolution < math.inf
        q = space.sample(torch.arange(16))
        assert bool(torch.isfinite(q).all()) and bool(space.contains(q).all())


# --- planning --------------------------------------------------------------------------------


def _wall(q):
    """A wall at x = 0.5 with one gap 0.4 < y < 0.6."""
    x, y = q[..., 0], q[..., 1]
    return ~(((x - 0.5).abs() < 0.05) & ((y - 0.5).abs() >= 0.1))


def _wall_inflated(q):
    x, y = q[..., 0], q[..., 1]
    return ~(((x - 0.5).abs() < 0.0525) & ((y - 0.5).abs() >= 0.0975))


@pytest.fixture(scope="module")
def planner():
    space = BoxSpace([0.0, 0.0], [1.0, 1.0], resolution=0.005)
    config = PRMConfig(knn="exact", num_samples=300, max_samples=600, seed=0, time_limit=None)
    prm = PRM(_wall_inflated, config, space=space)
    prm.build()
    return prm


POINTS = st.one_of(
    st.lists(st.floats(-0.5, 1.5), min_size=2, max_size=2),
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=1, max_size=3),
)


@SETTINGS
@given(POINTS, POINTS, st.sampled_from([torch.float32, torch.float64, torch.int64]))
def test_plan_raises_naming_start_or_goal_or_gives_valid_paths(planner, start, goal, dtype):
    try:
        s = torch.tensor(start, dtype=dtype)
        g = torch.tensor(goal, dtype=dtype)
    except (RuntimeError, OverflowError, ValueError):
        return  # not a tensor to plan with
    try:
        r = planner.plan(s, g)
    except InputError as exc:
        assert "start" in str(exc) or "goal" in str(exc)
        return
    assert r.status.shape == () and not bool(torch.isnan(r.cost))
    if bool(r.success):
        path = r.paths()[0]
        dense, n = interpolate_path(planner.space, path[None], torch.tensor([path.shape[0]]), 1e-3)
        assert bool(_wall(dense[0, : int(n[0])]).all())
        assert bool(planner.space.contains(path).all())


@SETTINGS
@given(
    st.lists(st.integers(-2, 7), min_size=1, max_size=3),
    st.one_of(
        st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0, 1e-300, True]),
        st.floats(1e-3, 10.0),
        st.integers(-1, 3),
    ),
    st.sampled_from(["interpolate", "cost", "shortcut", "motions"]),
)
def test_path_helpers_raise_naming_the_argument_or_answer(lengths, resolution, which):
    space = BoxSpace([0.0, 0.0], [1.0, 1.0], resolution=0.01)
    g = torch.Generator().manual_seed(len(lengths))
    path = torch.rand(len(lengths), 5, 2, generator=g)
    n = torch.tensor(lengths, dtype=torch.int64)
    try:
        if which == "interpolate":
            dense, m = interpolate_path(space, path, n, resolution)
            assert bool(torch.isfinite(dense).all()) and bool((m >= 0).all())
        elif which == "cost":
            c = path_cost(space, path, n)
            assert bool(torch.isfinite(c).all())
        elif which == "shortcut":
            out, m = shortcut_paths(space, lambda q, p: _wall(q), path, n, resolution, rounds=2)
            assert bool(torch.isfinite(out).all())
        else:
            ok = check_motions(space, lambda q, p: _wall(q), path[:, 0], path[:, 1], resolution)
            assert ok.shape == (len(lengths),)
    except InputError as exc:
        assert "lengths" in str(exc) or "resolution" in str(exc)
