"""Batched graph search against scipy's Dijkstra; path extraction; bad input; devices."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.sparse as sp
import torch
from scipy.sparse.csgraph import dijkstra

from torchplan.errors import InputError
from torchplan.planners import GraphSearch, extract_paths, graph_from_edges, shortest_paths
from torchplan.planners.dense_search import DenseSearch, trace_paths


def random_graph(v: int, e: int, seed: int, dtype=torch.float64):
    """A random undirected graph without duplicate edges or loops, positive weights."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randint(0, v, (e,), generator=g)
    w = torch.randint(0, v, (e,), generator=g)
    keep = u != w
    key = torch.unique(torch.minimum(u, w)[keep] * v + torch.maximum(u, w)[keep])
    u, w = key // v, key % v
    weight = (torch.rand(u.shape[0], generator=g, dtype=torch.float64) + 0.01).to(dtype)
    return u, w, weight


def geometric_graph(n: int, k: int, seed: int):
    """k-nearest-neighbour graph of random points in the unit square, Euclidean weights."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 2, generator=g, dtype=torch.float64)
    nbr = torch.cdist(x, x).topk(k + 1, largest=False).indices[:, 1:]
    u = torch.arange(n)[:, None].expand(n, k).reshape(-1)
    v = nbr.reshape(-1)
    key = torch.unique(torch.minimum(u, v) * n + torch.maximum(u, v))
    u, v = key // n, key % n
    return x, u, v, (x[u] - x[v]).norm(dim=-1)


def scipy_matrix(v, u, w, weight):
    return sp.coo_matrix((weight.double().numpy(), (u.numpy(), w.numpy())), shape=(v, v)).tocsr()


@pytest.mark.parametrize(
    ("mode", "delta", "seed"),
    [
        (m, d, s)
        for m, d, s in itertools.product(["frontier", "dense"], [None, 0.2], [0, 1, 2])
        if not (m == "dense" and d)
    ],
)
def test_all_distances_match_dijkstra(mode, delta, seed):
    v = 400
    u, w, weight = random_graph(v, 1600, seed)
    graph = graph_from_edges(v, u, w, weight)
    sources = torch.tensor([[0], [7], [123], [399]])
    res = shortest_paths(graph, sources, mode=mode, delta=delta)
    ref = dijkstra(scipy_matrix(v, u, w, weight), directed=False, indices=sources[:, 0].numpy())
    assert np.allclose(res.dist.numpy(), ref, rtol=1e-12)
    assert res.goal_cost.shape == (4, 0)
    # predecessors give paths whose costs are the distances
    ends = torch.randint(0, v, (4,), generator=torch.Generator().manual_seed(seed))
    reach = torch.isfinite(res.dist[torch.arange(4), ends])
    verts, entries, lengths = extract_paths(graph, res.pred, torch.arange(4), ends)
    for q in range(4):
        if not bool(reach[q]):
            continue
        n = int(lengths[q])
        path, hop = verts[q, :n], entries[q, : n - 1]
        assert int(path[0]) == int(sources[q, 0]) and int(path[-1]) == int(ends[q])
        assert torch.equal(graph.src[hop], path[:-1]) and torch.equal(graph.dst[hop], path[1:])
        assert float(graph.weight[hop].sum()) == pytest.approx(ref[q, int(ends[q])], rel=1e-12)


def test_multi_source_costs_match_a_super_source():
    v = 300
    u, w, weight = random_graph(v, 1200, 5)
    graph = graph_from_edges(v, u, w, weight)
    sources = torch.tensor([[3, 50, 200, -1]])
    cost = torch.tensor([[0.5, 0.0, 1.25, 0.0]], dtype=torch.float64)
    res = shortest_paths(graph, sources, cost)
    # oracle: a super source (vertex v) linked to each source with its start cost
    su = torch.cat([u, torch.full((3,), v)])
    sw = torch.cat([w, sources[0, :3]])
    sweight = torch.cat([weight, cost[0, :3] + 1e-300])
    ref = dijkstra(scipy_matrix(v + 1, su, sw, sweight), directed=False, indices=[v])[0, :v]
    assert np.allclose(res.dist[0].numpy(), ref, rtol=1e-12)


@pytest.mark.parametrize("mode", ["frontier", "dense"])
def test_targets_and_heuristic_give_exact_goal_costs(mode):
    x, u, v, weight = geometric_graph(600, 6, 3)
    graph = graph_from_edges(600, u, v, weight)
    ref = dijkstra(scipy_matrix(600, u, v, weight), directed=False, indices=[0, 10, 20])
    goals = torch.tensor([599, 300, 450])
    targets = goals[:, None, None]
    h = (x[None, :, :] - x[goals][:, None, :]).norm(dim=-1)  # admissible: straight-line distance
    for heuristic in (None, h):
        res = shortest_paths(
            graph, torch.tensor([[0], [10], [20]]), targets=targets, heuristic=heuristic, mode=mode
        )
        expect = torch.tensor(ref[[0, 1, 2], goals.numpy()])
        finite = torch.isfinite(expect)
        assert torch.allclose(res.goal_cost[:, 0][finite], expect[finite], rtol=1e-12)
        assert bool(torch.isinf(res.goal_cost[:, 0][~finite]).all())
        assert bool((res.goal_slot[:, 0][finite] == 0).all())


def test_groups_and_direct_costs():
    # two disjoint copies of a graph (a block-diagonal roadmap of two problems)
    v = 200
    u, w, weight = random_graph(v, 800, 9)
    graph = graph_from_edges(
        2 * v, torch.cat([u, u + v]), torch.cat([w, w + v]), torch.cat([weight, weight * 2])
    )
    ref = dijkstra(scipy_matrix(v, u, w, weight), directed=False, indices=[1])[0]
    group = torch.arange(2 * v) // v
    targets = torch.tensor([[[150, 20], [v + 150, v + 20]]])
    tcost = torch.tensor([[[0.1, 0.3], [0.1, 0.3]]], dtype=torch.float64)
    direct = torch.tensor([[float("inf"), 0.05]], dtype=torch.float64)
    res = shortest_paths(
        graph,
        torch.tensor([[1, v + 1]]),
        targets=targets,
        target_cost=tcost,
        direct_cost=direct,
        vertex_group=group,
    )
    best0 = min(ref[150] + 0.1, ref[20] + 0.3)
    assert float(res.goal_cost[0, 0]) == pytest.approx(best0, rel=1e-12)
    assert int(res.goal_slot[0, 0]) == (0 if ref[150] + 0.1 <= ref[20] + 0.3 else 1)
    assert float(res.goal_cost[0, 1]) == pytest.approx(0.05) and int(res.goal_slot[0, 1]) == -1


def test_unreachable_and_empty():
    graph = graph_from_edges(4, torch.tensor([0]), torch.tensor([1]), torch.tensor([1.0]))
    res = shortest_paths(graph, torch.tensor([[0]]), targets=torch.tensor([[[3]]]))
    assert bool(torch.isinf(res.goal_cost).all()) and int(res.goal_slot[0, 0]) == -1
    verts, _, lengths = extract_paths(graph, res.pred, torch.tensor([0]), torch.tensor([1]))
    assert verts[0, : int(lengths[0])].tolist() == [0, 1]
    none = shortest_paths(graph, torch.tensor([[-1]]))
    assert bool(torch.isinf(none.dist).all())


def test_bad_input():
    graph = graph_from_edges(3, torch.tensor([0]), torch.tensor([1]), torch.tensor([1.0]))
    with pytest.raises(InputError, match="sources"):
        shortest_paths(graph, torch.tensor([0, 1]))
    with pytest.raises(InputError, match="sources"):
        shortest_paths(graph, torch.tensor([[0.0]]))
    with pytest.raises(InputError, match="mode"):
        shortest_paths(graph, torch.tensor([[0]]), mode="fast")
    with pytest.raises(InputError, match="source_cost"):
        shortest_paths(graph, torch.tensor([[0]]), torch.zeros(2, 2))


def test_device(device):
    v = 300
    u, w, weight = random_graph(v, 1200, 4, dtype=torch.float32)
    ref = dijkstra(scipy_matrix(v, u, w, weight), directed=False, indices=[0, 5])
    graph = graph_from_edges(v, u.to(device), w.to(device), weight.to(device))
    for mode in ("frontier", "dense"):
        res = shortest_paths(graph, torch.tensor([[0], [5]], device=device), mode=mode)
        assert res.dist.device == device
        assert np.allclose(res.dist.cpu().numpy(), ref, rtol=1e-5)


@pytest.mark.parametrize(("use_heuristic", "delta"), [(False, None), (True, None), (True, 0.1)])
def test_resumable_search_after_blocking_matches_a_fresh_dijkstra(use_heuristic, delta):
    x, u, v, weight = geometric_graph(500, 6, 8)
    goals = torch.tensor([499, 250])
    sources = torch.tensor([[0, 1], [10, 11]])
    source_cost = torch.tensor([[0.0, 0.05], [0.0, 0.02]], dtype=torch.float64)
    targets = goals[:, None, None]
    h = (x[None] - x[goals][:, None]).norm(dim=-1) if use_heuristic else None
    graph = graph_from_edges(500, u, v, weight.clone())
    search = GraphSearch(graph, sources, source_cost, targets=targets, heuristic=h, delta=delta)
    res = search.run()
    g = torch.Generator().manual_seed(0)
    alive = torch.ones(u.shape[0], dtype=torch.bool)
    for step in range(6):
        # block the edges of the current best paths (what lazy PRM does) plus a few random ones
        ends = targets[:, 0, 0]
        reach = torch.isfinite(res.goal_cost[:, 0])
        _, entries, _ = extract_paths(graph, res.pred, torch.arange(2)[reach], ends[reach])
        cut = graph.edge_id[entries[entries >= 0]]
        cut = torch.cat([cut, torch.randint(0, u.shape[0], (5,), generator=g)])
        alive[cut] = False
        blocked = torch.isin(graph.edge_id, cut).nonzero().squeeze(1)
        new_cost = source_cost.clone()
        if step == 2:  # a start link turns out blocked
            new_cost[0, 0] = float("inf")
            source_cost = new_cost
        search.update(blocked, source_cost=new_cost)
        res = search.run()
        # oracle: Dijkstra on the surviving edges from a super source
        su = torch.cat([u[alive], torch.full((4,), 500)])
        sv = torch.cat([v[alive], sources.reshape(-1)])
        sw = torch.cat([weight[alive], source_cost.reshape(-1) + 1e-300])
        keep = torch.isfinite(sw)
        for r in range(2):
            rows = torch.cat([torch.ones(alive.sum(), dtype=torch.bool), torch.arange(4) // 2 == r])
            m = keep & rows
            ref = dijkstra(scipy_matrix(501, su[m], sv[m], sw[m]), directed=False, indices=[500])[0]
            expect = ref[int(goals[r])]
            got = float(res.goal_cost[r, 0])
            assert (math.isinf(expect) and math.isinf(got)) or got == pytest.approx(
                expect, rel=1e-9
            )


def test_dense_blocks_and_fixed_depth_traces_match_extract_paths():
    _, u, v, weight = geometric_graph(500, 6, 11)
    graph = graph_from_edges(500, u, v, weight)
    sources = torch.tensor([[0], [7], [123]])
    ref = shortest_paths(graph, sources, mode="frontier")
    search = DenseSearch(graph, sources, torch.zeros(3, 1, dtype=weight.dtype))
    assert bool(search.sweep(2))  # still changing after two sweeps
    while bool(search.sweep(3)):
        pass
    assert torch.allclose(search.dist, ref.dist, rtol=1e-12)
    assert bool(search.sweep(4)) is False  # sweeps after convergence change nothing
    rows = torch.tensor([0, 1, 2, 0])
    ends = torch.tensor([499, 250, 3, -1])
    verts, entries, lengths = extract_paths(graph, search.pred, rows, ends)
    t_verts, t_entries, t_lengths, cut = trace_paths(graph, search.pred, rows, ends, search.sweeps)
    assert not bool(cut) and torch.equal(t_lengths, lengths)
    h = verts.shape[1]
    assert torch.equal(t_verts[:, :h], verts) and bool((t_verts[:, h:] == -1).all())
    assert torch.equal(t_entries[:, : h - 1], entries) and bool((t_entries[:, h - 1 :] < 0).all())
    short = trace_paths(graph, search.pred, rows, ends, 1)
    assert bool(short[3])  # a chain longer than the steps is flagged
