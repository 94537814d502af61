"""Property tests of the kNN entry points: for any input, an InputError that names the argument,
or an answer that agrees with the oracle (brute force in float64 by differences; a dict for the
cuckoo table). Never a crash, a NaN, or a wrong distance.

Inputs mix offsets, units from 1e-20 to 1e20, duplicates, outliers up to 3e38 and non-finite
values, with k from 1 to past N and arguments of the wrong type.
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from torchplan.errors import CuckooBuildError, InputError
from torchplan.knn import CuckooTable, KNNResult, LSHConfig, LSHIndex, knn_brute

DTYPES = st.sampled_from([torch.float32, torch.float64])
UNITS = st.sampled_from([1.0, 1e-20, 1e20, 3.0, 1e-3])
OFFSETS = st.sampled_from([0.0, 1e3, -1e6, 1e8])
OUTLIERS = st.sampled_from([1e8, -1e15, 1e30, 3e38, float("inf"), float("nan")])
SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def point_sets(draw, max_n: int = 40, max_dim: int = 4):
    """(N, D) points: a grid (duplicates and ties) or uniform values, in some unit, offset,
    with a few outliers."""
    dtype = draw(DTYPES)
    n = draw(st.integers(1, max_n))
    dim = draw(st.integers(1, max_dim))
    gen = torch.Generator().manual_seed(draw(st.integers(0, 2**31)))
    if draw(st.booleans()):
        base = torch.randint(0, 3, (n, dim), generator=gen).to(torch.float64)
    else:
        base = torch.rand(n, dim, generator=gen, dtype=torch.float64)
    pts = base * draw(UNITS) + draw(OFFSETS)
    for _ in range(draw(st.sampled_from([0, 0, 0, 1, 2]))):
        row, col = draw(st.integers(0, n - 1)), draw(st.integers(0, dim - 1))
        pts[row, col] = draw(OUTLIERS)
    return pts.to(dtype)


def queries_like(draw, points: torch.Tensor):
    if draw(st.booleans()):
        return None
    q = draw(st.integers(0, 6))
    gen = torch.Generator().manual_seed(draw(st.integers(0, 2**31)))
    pick = torch.randint(0, points.shape[0], (q,), generator=gen)
    jitter = torch.rand(q, points.shape[1], generator=gen, dtype=torch.float64)
    out = points.double()[pick] + jitter * draw(UNITS)
    if q and draw(st.booleans()):
        out[0, 0] = draw(OUTLIERS)
    return out.to(points.dtype)


K_VALUES = st.one_of(
    st.integers(1, 50),
    st.integers(1, 50),
    st.integers(1, 50),
    st.sampled_from([0, -1, 10**12, 2.5, True, "3", None]),
)


def names_argument(err: InputError, function: str, arguments: tuple[str, ...]) -> bool:
    text = str(err)
    event(f"refused: {text.split(':')[0]}")
    return any(text.startswith(f"{function}({a})") for a in arguments)


def oracle(points: torch.Tensor, queries: torch.Tensor, exclude_self: bool) -> torch.Tensor:
    """(Q, N) distances in float64 by differences (inf for each point itself)."""
    d = (queries.double()[:, None, :] - points.double()[None, :, :]).square().sum(-1).sqrt()
    if exclude_self:
        d.fill_diagonal_(float("inf"))
    return d


def tolerance(points: torch.Tensor, queries: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """(Q, N) bound on float rounding: a few ulps of the coordinates measured from the points'
    median (the frame the distances are computed in) and of the distance itself."""
    eps = torch.finfo(points.dtype).eps
    c = points.double().median(0).values
    px = (points.double() - c).norm(dim=1)
    qx = (queries.double() - c).norm(dim=1)
    return 16 * eps * (px[None, :] + qx[:, None] + d.nan_to_num(posinf=0.0))


def check_answer(res: KNNResult, points, queries, k: int, exact: bool) -> None:
    """``res`` agrees with the float64 oracle: shapes, padding, true distances, no repeats,
    each point itself excluded from all-kNN, and (for exact answers) the k nearest."""
    exclude_self = queries is None
    qs = points if exclude_self else queries
    event("answered")
    nq, n = qs.shape[0], points.shape[0]
    assert res.idx.shape == (nq, k) and res.dists.shape == (nq, k)
    assert res.idx.dtype == torch.int64 and res.dists.dtype == points.dtype
    if nq == 0:
        return
    assert not torch.isnan(res.dists).any()
    valid = res.idx >= 0
    assert torch.equal(torch.isinf(res.dists), ~valid)
    assert ((res.idx >= -1) & (res.idx < n)).all()
    assert (res.dists[:, 1:] >= res.dists[:, :-1]).all()
    srt = torch.sort(res.idx, 1).values
    assert not ((srt[:, 1:] == srt[:, :-1]) & (srt[:, 1:] >= 0)).any()
    avail = n - 1 if exclude_self else n
    assert not valid[:, min(k, avail) :].any()
    d = oracle(points, qs, exclude_self)
    tol = tolerance(points, qs, d)
    got = d.gather(1, res.idx.clamp(min=0))
    err = (res.dists.double() - got).abs()
    assert (err[valid] <= tol.gather(1, res.idx.clamp(min=0))[valid]).all()
    if exact:
        assert valid[:, : min(k, avail)].all()
        kk = min(k, avail)
        want = torch.sort(d, 1).values[:, :kk]
        slack = tol.amax(1, keepdim=True)
        assert (got[:, :kk] <= want + 2 * slack).all()


@SETTINGS
@given(data=st.data(), points=point_sets())
def test_knn_brute_agrees_with_the_oracle_or_names_the_argument(data, points):
    k = data.draw(K_VALUES)
    queries = queries_like(data.draw, points)
    weights = None
    if data.draw(st.booleans()):
        weights = torch.tensor(
            data.draw(st.lists(st.sampled_from([0.5, 2.0, 1e-3, 0.0, -1.0, 1e10]),
                               min_size=points.shape[1], max_size=points.shape[1])),
            dtype=points.dtype,
        )  # fmt: skip
    try:
        res = knn_brute(points, k, queries, weights=weights)
    except InputError as err:
        assert names_argument(err, "knn_brute", ("points", "k", "queries", "weights")), err
        return
    pts = points if weights is None else points * weights
    qs = None if queries is None else (queries if weights is None else queries * weights)
    check_answer(res, pts, qs, k, exact=True)


CONFIGS = st.sampled_from(
    [
        {},
        {"num_tables": 1, "num_probes": 0},
        {"num_tables": 2, "num_probes": 8, "tile_size": 4},
        {"num_tables": 1, "bucket_width": 1e-30},
        {"num_tables": 1, "bucket_width": 1e30},
        {"tile_size": 1, "bucket_budget": 2},
        {"num_tables": 0},
        {"bucket_width": float("nan")},
        {"tile_size": 2.5},
        {"cuckoo_load": 2.0},
        {"seed": "zero"},
    ]
)


@SETTINGS
@given(data=st.data(), points=point_sets(), config=CONFIGS)
def test_lsh_index_answers_true_distances_or_names_the_argument(data, points, config):
    k = data.draw(K_VALUES)
    queries = queries_like(data.draw, points)
    try:
        index = LSHIndex(points, LSHConfig(**config))
    except InputError as err:
        named = names_argument(err, "LSHIndex", ("points",))
        assert named or str(err).startswith("LSHConfig("), err
        return
    assert index.estimated_recall is None or 0.0 <= index.estimated_recall <= 1.0
    assert math.isfinite(index.bucket_width) and index.bucket_width > 0
    try:
        res = index.all_knn(k) if queries is None else index.query(queries, k)
    except InputError as err:
        names = ("k", "queries") if queries is not None else ("k",)
        fn = "LSHIndex.all_knn" if queries is None else "LSHIndex.query"
        assert names_argument(err, fn, names), err
        return
    check_answer(res, points, queries, k, exact=False)


@settings(max_examples=150, deadline=None)
@given(
    keys=st.sets(st.integers(-(2**63), 2**63 - 1), max_size=300),
    probes=st.lists(st.integers(-(2**63), 2**63 - 1), max_size=50),
    subtables=st.integers(3, 5),
    load=st.floats(0.05, 0.95),
    rounds=st.one_of(st.none(), st.integers(1, 80)),
    rebuilds=st.integers(0, 3),
    seed=st.integers(-(2**40), 2**40),
)
def test_cuckoo_table_agrees_with_a_dict(keys, probes, subtables, load, rounds, rebuilds, seed):
    keys = sorted(keys)
    values = [(k * 2654435761) % 2**31 for k in keys]
    oracle = dict(zip(keys, values))
    try:
        table = CuckooTable.build(
            torch.tensor(keys, dtype=torch.int64), torch.tensor(values, dtype=torch.int64),
            num_subtables=subtables, load_factor=load, max_rounds=rounds,
            max_rebuilds=rebuilds, seed=seed,
        )  # fmt: skip
    except CuckooBuildError as err:  # a full table may fail to place every key: it says so
        assert "unplaced" in str(err) and str(len(keys)) in str(err)
        assume(False)
        return
    assert len(table) == len(keys)
    queries = keys + probes
    vals, found = table.lookup(torch.tensor(queries, dtype=torch.int64))
    for q, v, f in zip(queries, vals.tolist(), found.tolist()):
        assert f == (q in oracle)
        assert v == oracle.get(q, -1)


@pytest.mark.parametrize(
    "bad",
    [torch.tensor([1, 2], dtype=torch.int32), [1, 2], torch.tensor([[1]]), torch.tensor([1.0])],
)
def test_cuckoo_bad_keys_name_the_argument(bad):
    with pytest.raises(InputError, match=r"CuckooTable.build\(keys\)"):
        CuckooTable.build(bad)
