"""The host-sync and launch counter itself: every counted op is counted once, views and
sync-free ops are not, counters nest."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchplan._sync import SyncCounts, count_syncs

X = torch.arange(6.0) - 2.5
MASK = X > 0

# (what, code, op name in by_op)
SYNCING = [
    ("item", lambda: X[0].item(), "item"),
    ("bool", lambda: bool(MASK.any()), "item"),
    ("int", lambda: int(X.sum()), "item"),
    ("float", lambda: float(X[1]), "item"),
    ("tolist", lambda: X.tolist(), "tolist"),
    ("numpy", lambda: X.numpy(), "numpy"),
    ("np.asarray", lambda: np.asarray(X), "__array__"),
    ("cpu", lambda: X.cpu(), "cpu"),
    ("nonzero", lambda: torch.nonzero(MASK), "nonzero"),
    ("where(mask)", lambda: torch.where(MASK), "nonzero"),
    ("unique", lambda: torch.unique(X), "_unique2"),
    ("unique_consecutive", lambda: torch.unique_consecutive(X), "unique_consecutive"),
    ("masked_select", lambda: X.masked_select(MASK), "masked_select"),
    ("bool index", lambda: X[MASK], "index (bool mask)"),
    ("bool index put", lambda: X.clone().__setitem__(MASK, 0.0), "index_put_ (bool mask)"),
    (
        "repeat_interleave",
        lambda: torch.arange(3).repeat_interleave(torch.tensor([1, 2, 3])),
        "repeat_interleave (no output_size)",
    ),
    ("bincount", lambda: torch.bincount(torch.tensor([0, 2, 2])), "bincount"),
    ("equal", lambda: torch.equal(X, X), "equal"),
]

FREE = [
    ("view", lambda: X.view(2, 3)),
    ("slice", lambda: X[1:4]),
    ("expand", lambda: X[:1].expand(4)),
    ("permute", lambda: X.view(2, 3).t()),
    ("long index", lambda: X[torch.tensor([0, 3])]),
    ("masked_fill", lambda: X.masked_fill(MASK, 0.0)),
    ("where(c, a, b)", lambda: torch.where(MASK, X, 0.0)),
    ("nonzero_static", lambda: torch.nonzero_static(MASK, size=6)),
    (
        "repeat_interleave with output_size",
        lambda: torch.arange(3).repeat_interleave(torch.tensor([1, 2, 3]), output_size=6),
    ),
    ("repeat_interleave by an int", lambda: X.repeat_interleave(2)),
    ("to(cpu) of a CPU tensor", lambda: X.to("cpu")),
    ("sum", lambda: X.sum()),
]


@pytest.mark.parametrize(("what", "code", "name"), SYNCING, ids=[s[0] for s in SYNCING])
def test_each_syncing_op_counts_once(what, code, name):
    with count_syncs() as counts:
        code()
    assert counts.syncs == 1, (what, str(counts))
    assert counts.by_op == {name: 1}
    assert len(counts.sites) == 1 and counts.sites[0].endswith(name)
    assert counts.sites[0].startswith("test_syncs.py:")  # the caller's line outside torch


@pytest.mark.parametrize(("what", "code"), FREE, ids=[f[0] for f in FREE])
def test_sync_free_ops_count_none(what, code):
    with count_syncs() as counts:
        code()
    assert counts.syncs == 0, (what, str(counts))
    assert not counts.by_op and not counts.sites


def test_launches_count_kernels_not_views_or_allocations():
    with count_syncs() as counts:
        y = X.view(3, 2).t()[0]  # three views
        torch.empty(10)  # an allocation without a kernel
    assert counts.launches == 0
    with count_syncs() as counts:
        y = X + 1
        y = y * y
        y.add_(1)
        torch.zeros(3)
    assert counts.launches == 4 and counts.syncs == 0
    with count_syncs() as counts:
        X[MASK]  # one kernel (index) and one sync
    assert counts.launches == 1 and counts.syncs == 1


def test_counters_nest_and_report():
    with count_syncs() as outer:
        X.sum().item()
        with count_syncs() as inner:
            torch.nonzero(MASK)
            X.tolist()
    assert inner.syncs == 2 and inner.by_op == {"nonzero": 1, "tolist": 1}
    assert outer.syncs == 3 and outer.launches == inner.launches + 1
    assert "3 syncs" in str(outer) and "launches" in str(outer)
    assert str(SyncCounts()) == "0 syncs (none), 0 launches"


def test_sites_name_the_package_line():
    from torchplan.errors import check_finite

    with count_syncs() as counts:
        check_finite(X, "x")
    assert counts.syncs == 1
    assert counts.sites[0].startswith("torchplan/errors.py:")


def test_counting_changes_no_result():
    with count_syncs():
        got = (X[MASK] * 2).tolist(), torch.unique(X).tolist()
    assert got == ((X[MASK] * 2).tolist(), torch.unique(X).tolist())


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_device_to_host_copies_count_once():
    x = torch.arange(6.0, device="cuda")
    for code in (
        lambda: x.cpu(),
        lambda: x.tolist(),
        lambda: x.to("cpu"),
        lambda: x[0].item(),
        lambda: torch.empty(6).copy_(x),
    ):
        with count_syncs() as counts:
            code()
        assert counts.syncs == 1, str(counts)
    with count_syncs() as counts:
        x.to("cuda")
        torch.arange(3).to("cuda")  # host to device: no sync counted
    assert counts.syncs == 0, str(counts)
