"""Helpers of the LSH engine against plain-Python references and properties: cell and
position keys, self removal, window expansion, prism windows, selection, the estimates' brute
force."""

from __future__ import annotations

import itertools

import pytest
import torch

from torchplan.knn import LSHConfig, LSHIndex, knn_brute
from torchplan.knn import _probes as probes_module
from torchplan.knn._defaults import estimate_scale, exact_knn
from torchplan.knn._probes import probe_codes, template, tile_probes
from torchplan.knn._select import drop_self, smallest_k
from torchplan.knn._table import expand_windows, prism_axis
from torchplan.knn.hashing import (
    TableHash,
    cell_hilbert,
    morton_keys,
    orthogonal_directions,
    universal_hash,
)


@pytest.mark.parametrize(("m", "side"), [(1, 5), (2, 8), (3, 4), (3, 5), (4, 4), (6, 2)])
def test_cell_hilbert_walks_the_grid_one_step_at_a_time(m, side):
    """On a full grid the keys are distinct and, sorted, visit every cell moving one step along
    one axis each time (the Hilbert property); on a grid that is not a power of two, a step
    may skip over cells outside it but the keys stay distinct."""
    cells = torch.tensor(list(itertools.product(range(side), repeat=m)))
    keys = cell_hilbert(cells, torch.full((m,), side))
    assert torch.unique(keys).numel() == cells.shape[0]
    walk = cells[torch.argsort(keys)]
    steps = (walk[1:] - walk[:-1]).abs().sum(1)
    if side & (side - 1) == 0:
        assert (steps == 1).all()
    assert (walk[0] == 0).all()  # the curve starts at the origin


def test_cell_hilbert_keeps_leading_bits_when_too_wide():
    """8 coordinates of 20 bits do not fit in 62 bits: the keys are those of the leading 7."""
    cells = torch.randint(0, 1 << 20, (200, 8), generator=torch.Generator().manual_seed(0))
    keys = cell_hilbert(cells, torch.full((8,), 1 << 20))
    assert torch.equal(keys, cell_hilbert(cells >> 13, torch.full((8,), 1 << 7)))
    assert int(keys.max()) < 1 << 56
    assert cell_hilbert(cells[:, :0], torch.zeros(0, dtype=torch.int64)) is None


def zorder_reference(cell, bits):
    key = 0
    for b in range(bits - 1, -1, -1):
        for c in cell:
            key = (key << 1) | ((c >> b) & 1)
    return key


def test_morton_keys_unchanged():
    frac = torch.tensor([[0.0, 0.0], [0.99, 0.0], [0.0, 0.99], [0.5, 0.5]])
    keys = morton_keys(frac, bits=2)
    assert keys.tolist() == [0, zorder_reference([3, 0], 2), zorder_reference([0, 3], 2), 12]


@pytest.mark.parametrize(("width", "k"), list(itertools.product([1, 2, 5, 16], [1, 4, 15])))
def test_drop_self_matches_reference(width, k):
    gen = torch.Generator().manual_seed(width * 31 + k)
    rows = 64
    idx = torch.stack([torch.randperm(40, generator=gen)[:width] for _ in range(rows)])
    d = torch.rand(rows, width, generator=gen).sort(1).values
    own = torch.randint(0, width, (rows,), generator=gen)
    self_ids = torch.where(
        torch.rand(rows, generator=gen) < 0.6,
        idx.gather(1, own[:, None])[:, 0],
        torch.full((rows,), 99),  # not among the candidates
    )
    out_i, out_d = drop_self(idx, d, self_ids, k)
    for r in range(rows):
        ids, ds = idx[r].tolist(), d[r].tolist()
        s = int(self_ids[r])
        drop = ids.index(s) if s in ids else len(ids) - 1
        keep = [j for j in range(len(ids)) if j != drop][:k]
        assert out_i[r].tolist() == [ids[j] for j in keep]
        assert out_d[r].tolist() == [ds[j] for j in keep]


@pytest.mark.parametrize("n", [5, 97, 1000, 1537])
def test_exact_knn_matches_knn_brute(device, n):
    """The estimates' brute force (matrix product, group-minima selection, exact re-rank) gives
    knn_brute's distances, with and without excluding each query itself."""
    gen = torch.Generator().manual_seed(n)
    x = torch.rand(n, 4, generator=gen).to(device)
    k = min(6, n - 1)
    ids = torch.randperm(n, generator=gen)[: min(n, 50)].to(device)
    ref = knn_brute(x, k + 1, x[ids]).dists[:, 1:]  # the query itself comes first
    got = exact_knn(x, x[ids], k, ids)
    assert torch.allclose(got, ref, atol=1e-6)
    q = torch.rand(30, 4, generator=gen).to(device)
    kq = min(9, n)
    assert torch.allclose(exact_knn(x, q, kq), knn_brute(x, kq, q).dists, atol=1e-6)


def expand_reference(start, length, width, pad_pos):
    rows = []
    for s_row, l_row in zip(start.tolist(), length.tolist()):
        row = [p for s, l in zip(s_row, l_row) for p in range(s, s + l)]
        rows.append(row + [pad_pos] * (width - len(row)))
    return rows


def test_expand_windows_matches_reference():
    gen = torch.Generator().manual_seed(2)
    for nt, u, n_pts in [(1, 1, 10), (3, 5, 100), (7, 12, 1000)]:
        length = torch.randint(0, 9, (nt, u), generator=gen)
        length[0] = 0  # a row with no windows: all padding
        start = torch.randint(0, n_pts - 8, (nt, u), generator=gen)
        width = int(length.sum(1).max()) + 3
        out = expand_windows(start, length, width, n_pts)
        assert out.tolist() == expand_reference(start, length, width, n_pts)


def test_estimate_scale_subsampled_matches_the_kth_distance():
    """Above 65,536 points the k-th neighbour distance is estimated from a subset; at 10**6
    points the 1st neighbour there stands for the 15th, and without the Gamma-median scaling
    the estimate came out 5% short here (0.946). Now it matches the measured median."""
    n, k = 1_000_000, 15
    x = torch.rand(n, 5, generator=torch.Generator().manual_seed(7))
    r, dim = estimate_scale(x, k)
    sub = torch.randperm(n, generator=torch.Generator().manual_seed(8))[:300]
    true = float(knn_brute(x, k + 1, x[sub]).dists[:, k].median())
    assert abs(r / true - 1) < 0.03, (r, true)
    assert 4.0 < dim <= 5.0


@pytest.mark.parametrize(("width", "k"), [(40, 5), (512, 16), (4096, 16), (8192, 24), (1000, 3)])
def test_smallest_k_matches_topk(device, width, k):
    """The group-minima narrowing returns topk's values, with indices that point at them;
    ``sorted=False`` returns the same set. Rounded values make many ties."""
    gen = torch.Generator().manual_seed(width + k)
    d = (torch.rand(37, width, generator=gen) * 50).round().to(device)
    d[0] = float("inf")  # a row of padding only
    ref = torch.topk(d, k, dim=1, largest=False, sorted=True).values
    v, j = smallest_k(d, k)
    assert torch.equal(v, ref) and torch.equal(d.gather(1, j), v)
    assert (j[1:].sort(1).values.diff(1) > 0).all()  # distinct columns
    v, j = smallest_k(d, k, sorted=False)
    assert torch.equal(v.sort(1).values, ref) and torch.equal(d.gather(1, j), v)


@pytest.mark.parametrize(("dim", "hashes", "probes"), [(14, 7, 32), (7, 6, 40), (20, 20, 16)])
def test_probe_codes_are_the_moved_cells(dim, hashes, probes):
    """Each probe's code, key and in-range flag are those of ``g`` with the template set's
    sides moved (checked one query and one set at a time); 20 hashes need several code words.
    Queries reach past the points' range, so some probes leave it."""
    x = torch.rand(3000, dim, generator=torch.Generator().manual_seed(6))
    width = 0.5 if hashes < 20 else 0.05
    index = LSHIndex(x, LSHConfig(num_tables=1, num_hashes=hashes, bucket_width=width))
    t = index.tables[0]
    assert (t.layout.num_words > 1) == (hashes == 20)
    q = torch.rand(40, dim, generator=torch.Generator().manual_seed(7)) * 1.2 - 0.1
    code, key, ok, _, _ = probe_codes(t, q, probes)
    g, frac = t.hash.lsh(q)
    m = t.hash.num_pstable
    sets = template(m, probes)
    assert code.shape == (1 + sets.shape[0], 40, t.layout.num_words)
    for r in range(40):
        order = torch.cat([frac[r], 1 - frac[r]]).argsort().tolist()
        for p in range(sets.shape[0] + 1):
            moved = g[r].clone()
            if p:
                for j in torch.nonzero(sets[p - 1]).squeeze(1).tolist():
                    moved[order[j] % m] += -1 if order[j] < m else 1
            # a probe is found only from a home cell in the indexed range
            inside = bool(t.layout.in_range(moved) & t.layout.in_range(g[r]))
            assert bool(ok[p, r]) == inside
            assert int(key[p, r]) == int(universal_hash(moved, t.hash.coeffs))
            if inside:
                assert code[p, r].tolist() == t.layout.encode(moved).tolist()


@pytest.mark.parametrize("spherical", [False, True])
@pytest.mark.parametrize("by_map", [False, True])
def test_tile_cells_are_each_tiles_distinct_probed_buckets(monkeypatch, by_map, spherical):
    """Each tile scans every bucket its members probe, once, in a window of at most the
    budget inside the bucket: found by a sort of the tile's probes, or by a (tile, code)
    presence map where codes span few values (its keys decoded from the codes, sign-hash
    columns included). Small buckets (budget 6) make many overfull."""
    x = torch.rand(6000, 10, generator=torch.Generator().manual_seed(12))
    extra = {}
    if spherical:  # the last 4 columns unit vectors, hashed by signs beside 5 p-stable hashes
        x[:, 6:] = torch.nn.functional.normalize(x[:, 6:] - 0.5, dim=1)
        extra = {"spherical": ((6, 10),), "sign_hashes": 3}
    cfg = LSHConfig(
        num_tables=1, num_hashes=5, num_probes=32, tile_size=96, bucket_budget=6, **extra
    )
    index = LSHIndex(x, cfg)
    t, tile, probes = index.tables[0], 96, 32
    assert t.axis is None and t.layout.num_words == 1 and t.max_count > 6
    assert t.hash.sign_proj.shape[0] == (3 if spherical else 0)
    assert t.layout.span <= probes_module._MAP_SPAN * tile * (probes + 1)  # the map would apply
    calls = []
    real = probes_module._cells_by_map
    monkeypatch.setattr(probes_module, "_MAP_SPAN", probes_module._MAP_SPAN if by_map else 0)
    monkeypatch.setattr(
        probes_module, "_cells_by_map", lambda *a, **k: calls.append(1) or real(*a, **k)
    )
    nt = 5
    rows = t.perm[: nt * tile]
    start, length, home = tile_probes(
        t, index._x[rows], rows, tile, probes, budget=index.bucket_budget, reach=index._reach
    )
    assert home is None and len(calls) == int(by_map)
    code, _, ok, _, _ = probe_codes(t, index._x[rows], probes)
    bucket_of = {c[0]: b for b, c in enumerate(t.code.tolist())}
    for i in range(nt):
        want = {
            bucket_of[c]
            for c, inside in zip(
                code[:, i * tile : (i + 1) * tile, 0].reshape(-1).tolist(),
                ok[:, i * tile : (i + 1) * tile].reshape(-1).tolist(),
            )
            if inside and c in bucket_of
        }
        got = []
        for s, n in zip(start[i].tolist(), length[i].tolist()):
            if n == 0:
                continue
            b = int(t.bpos[s])
            bs, bc = int(t.start[b]), int(t.count[b])
            assert n == min(bc, 6) and bs <= s and s + n <= bs + bc
            got.append(b)
        assert len(got) == len(set(got)) and set(got) == want


@pytest.mark.parametrize(("count", "dim"), [(1, 3), (6, 7), (7, 7), (16, 5)])
def test_orthogonal_directions_are_orthogonal_rotation_rows(count, dim):
    """Rows of length √dim, orthogonal within each block of ``dim``, the same for the same
    generator seed and different for another."""
    a = orthogonal_directions(count, dim, torch.Generator().manual_seed(8))
    assert a.shape == (count, dim) and a.dtype == torch.float64
    assert torch.allclose(a.norm(dim=1), torch.full((count,), dim**0.5, dtype=torch.float64))
    for lo in range(0, count, dim):
        blk = a[lo : lo + dim]
        gram = blk @ blk.T
        assert torch.allclose(gram, dim * torch.eye(blk.shape[0], dtype=torch.float64), atol=1e-9)
    assert torch.equal(a, orthogonal_directions(count, dim, torch.Generator().manual_seed(8)))
    assert not torch.equal(a, orthogonal_directions(count, dim, torch.Generator().manual_seed(9)))
    # the directions spread over the sphere: no sign or axis preferred
    many = orthogonal_directions(4000 * dim, dim, torch.Generator().manual_seed(10)) / dim**0.5
    assert float(many.mean(0).abs().max()) < 0.03
    assert torch.allclose(
        many.square().mean(0), torch.full((dim,), 1 / dim, dtype=torch.float64), atol=0.02
    )


def test_draw_keeps_sign_hashed_columns_out_of_the_directions():
    gen = torch.Generator().manual_seed(11)
    th = TableHash.draw(7, 3, 0.5, None, ((3, 7),), 4, gen, torch.float64)
    assert (th.proj[:, 3:] == 0).all()
    assert torch.allclose(th.proj @ th.proj.T, 3 * torch.eye(3, dtype=torch.float64), atol=1e-9)


def test_prism_axis_is_orthogonal_to_the_hashes():
    gen = torch.Generator().manual_seed(3)
    th = TableHash.draw(7, 6, 0.5, None, (), 4, gen, torch.float64)
    axis = prism_axis(th, ())
    assert abs(float(axis.norm()) - 1) < 1e-12
    assert float((th.proj @ axis).abs().max()) < 1e-12
    assert prism_axis(TableHash.draw(7, 7, 0.5, None, (), 4, gen, torch.float64), ()) is None
    assert prism_axis(TableHash.draw(7, 5, 0.5, None, (), 4, gen, torch.float64), ()) is None
    # unit-vector columns are sign-hashed: the axis lies in the Euclidean ones
    th = TableHash.draw(6, 2, 0.5, None, ((3, 6),), 4, gen, torch.float64)
    axis = prism_axis(th, ((3, 6),))
    assert (axis[3:] == 0).all() and float((th.proj @ axis).abs().max()) < 1e-12


def test_prism_windows_hold_every_point_within_reach():
    """In 7-D with 6 hashes the cells are prisms: each tile scans the part of a probed cell
    within the reach of its members along the axis. Every point of the cell in that range is
    in the window (budget permitting), the window lies in the cell, and the step counts are
    the bucket's points below each step."""
    x = torch.rand(20000, 7, generator=torch.Generator().manual_seed(4))
    index = LSHIndex(x, LSHConfig(num_tables=1, num_probes=32))
    t = index.tables[0]
    assert t.axis is not None and t.tile_order is not None
    along = index._x[t.perm] @ t.axis  # (N,) in the table's order
    steps = t.below.shape[1] - 1
    at = torch.floor((along - t.axis_low) / t.step).clamp(0, steps - 1).long()
    for b in torch.randint(0, t.start.numel(), (50,)).tolist():
        s, c = int(t.start[b]), int(t.count[b])
        assert (along[s : s + c].diff() >= 0).all()  # sorted along the axis in the bucket
        ref = [int((at[s : s + c] < j).sum()) for j in range(steps + 1)]
        assert t.below[b].tolist() == ref
    tile = index.tile_size
    rows = t.tile_order[: 8 * tile]
    start, length, _ = tile_probes(
        t, index._x[rows], rows, tile, 32, budget=index.bucket_budget, reach=index._reach
    )
    reach = index._reach
    checked = scanned = cells = 0
    for i in range(8):
        mem = index._x[rows[i * tile : (i + 1) * tile]] @ t.axis
        lo, hi = float(mem.min()) - reach, float(mem.max()) + reach
        for s, n in zip(start[i].tolist(), length[i].tolist()):
            if n == 0:
                continue
            b = int(t.bpos[s])
            bs, bc = int(t.start[b]), int(t.count[b])
            assert bs <= s and s + n <= bs + bc  # inside its bucket
            scanned, cells = scanned + n, cells + bc
            inside = ((along[bs : bs + bc] >= lo) & (along[bs : bs + bc] <= hi)).nonzero()
            if n < index.bucket_budget and inside.numel():
                assert s <= bs + int(inside.min()) and bs + int(inside.max()) < s + n
                checked += 1
    assert checked > 100
    assert scanned < 0.9 * cells  # the windows cut the cells
    # queries that are not indexed points are tiled and windowed the same way
    q = torch.rand(2000, 7, generator=torch.Generator().manual_seed(5))
    found = index.query(q, 15).idx
    exact = knn_brute(x, 15, q).idx
    assert (found[:, :, None] == exact[:, None, :]).any(1).float().mean() >= 0.95
