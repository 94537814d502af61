"""CuckooTable against a dict: insert-then-lookup exact, absent keys not found, bad input."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchplan.errors import CuckooBuildError, InputError
from torchplan.knn import CuckooTable

INT64 = st.integers(min_value=-(2**63), max_value=2**63 - 1)


@settings(max_examples=60, deadline=None)
@given(st.sets(INT64, min_size=1, max_size=400), st.lists(INT64, max_size=200), st.integers(0, 5))
def test_matches_dict(keys, probes, seed):
    keys = sorted(keys)
    values = [(7 * i + 3) % 1000 - 500 for i in range(len(keys))]
    oracle = dict(zip(keys, values))
    table = CuckooTable.build(torch.tensor(keys), torch.tensor(values), seed=seed)
    queries = keys + probes
    vals, found = table.lookup(torch.tensor(queries, dtype=torch.int64))
    for q, v, f in zip(queries, vals.tolist(), found.tolist()):
        assert f == (q in oracle)
        assert v == (oracle[q] if q in oracle else -1)


@pytest.mark.parametrize("kind", ["random", "consecutive", "strided"])
def test_large_builds_at_load_07(device, kind):
    n = 200_000
    gen = torch.Generator().manual_seed(1)
    if kind == "random":
        keys = torch.unique(torch.randint(-(2**62), 2**62, (n,), generator=gen))
    elif kind == "consecutive":
        keys = torch.arange(n)
    else:
        keys = torch.arange(n) * (1 << 22)  # identical low chunk: stresses the key split
    keys = keys[torch.randperm(keys.numel(), generator=gen)].to(device)
    table = CuckooTable.build(keys, load_factor=0.7)
    assert table.load_factor >= 0.7 - 1e-3
    vals, found = table.lookup(keys)
    assert bool(found.all())
    assert torch.equal(vals, torch.arange(keys.numel(), device=device))
    absent = keys.max() + 1 + torch.arange(1000, device=device)
    _, found = table.lookup(absent)
    assert not bool(found.any())


def test_lookup_keeps_shape_and_device(device):
    table = CuckooTable.build(torch.arange(10, device=device) * 3)
    q = torch.tensor([[0, 1], [3, 27]], device=device)
    vals, found = table.lookup(q)
    assert vals.shape == (2, 2) and found.shape == (2, 2)
    assert vals.device == q.device
    assert found.tolist() == [[True, False], [True, True]]
    assert vals.tolist() == [[0, -1], [1, 9]]


def test_deterministic():
    keys = torch.randperm(5000) * 11
    a = CuckooTable.build(keys, seed=3)
    b = CuckooTable.build(keys, seed=3)
    assert torch.equal(a.slot_item, b.slot_item)


def test_failure_reports_numbers():
    # One eviction round cannot place 3000 keys at load 0.95: every attempt fails, with numbers.
    with pytest.raises(
        CuckooBuildError, match=r"of 3000 keys still unplaced after 2 attempts of 1"
    ):
        CuckooTable.build(torch.arange(3000), load_factor=0.95, max_rebuilds=1, max_rounds=1)


@pytest.mark.parametrize(
    ("keys", "kwargs", "match"),
    [
        (torch.tensor([1.0, 2.0]), {}, "int64"),
        (torch.tensor([[1, 2]]), {}, r"shape \(N,\)"),
        (torch.tensor([1, 2, 2]), {}, "unique"),
        (torch.tensor([1, 2]), {"num_subtables": 2}, "num_subtables"),
        (torch.tensor([1, 2]), {"load_factor": 1.5}, "load_factor"),
        (torch.tensor([1, 2]), {"values": torch.tensor([1])}, "values"),
    ],
)
def test_bad_input(keys, kwargs, match):
    with pytest.raises(InputError, match=match):
        CuckooTable.build(keys, **kwargs)


def test_bad_lookup():
    table = CuckooTable.build(torch.arange(5))
    with pytest.raises(InputError, match="int64"):
        table.lookup(torch.tensor([1.0]))
