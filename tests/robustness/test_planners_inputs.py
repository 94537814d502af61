"""Bad arguments to the planners' public entry points raise an InputError naming the argument
(these raised TypeError, ValueError, IndexError, OverflowError or ran out of memory before)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch

from torchplan.errors import InputError
from torchplan.planners import (
    PRM,
    BoxSpace,
    ConfigSpace,
    Graph,
    PRMConfig,
    SE3Space,
    check_motions,
    extract_paths,
    graph_from_edges,
    interpolate_path,
    plan_batch,
    shortcut_paths,
    shortest_paths,
    space_from_robot,
)

SQUARE = BoxSpace([0.0, 0.0], [1.0, 1.0])
G = graph_from_edges(3, torch.tensor([0, 1]), torch.tensor([1, 2]), torch.tensor([1.0, 1.0]))
ALL = lambda q, p=None: torch.ones(q.shape[:-1], dtype=torch.bool)  # noqa: E731
Q0, Q1 = torch.zeros(3, 2), torch.ones(3, 2)
PATH, LENGTHS = (
    torch.rand(2, 5, 2, generator=torch.Generator().manual_seed(0)),
    torch.tensor([5, 3]),
)
CFG = PRMConfig(knn="exact", num_samples=50, time_limit=None)

CASES = {
    "BoxSpace(continuous)": lambda: BoxSpace([0.0], [1.0], continuous="x"),
    "BoxSpace: infinite diameter": lambda: BoxSpace(
        torch.zeros(1, dtype=torch.float64),
        torch.tensor([1e300], dtype=torch.float64),
        weights=torch.tensor([1e300], dtype=torch.float64),
    ),
    "SE3Space(rotation_weight) text": lambda: SE3Space([0.0] * 3, [1.0] * 3, rotation_weight="x"),
    "SE3Space(rotation_weight) None": lambda: SE3Space([0.0] * 3, [1.0] * 3, rotation_weight=None),
    "from_state_dict lacks": lambda: ConfigSpace.from_state_dict({"kind": "box"}),
    "from_state_dict(state)": lambda: ConfigSpace.from_state_dict(None),
    "graph_from_edges(num_vertices)": lambda: graph_from_edges(
        -1, torch.tensor([0]), torch.tensor([1]), torch.tensor([1.0])
    ),
    "graph_from_edges(v)": lambda: graph_from_edges(
        2, torch.tensor([0]), torch.tensor([5]), torch.tensor([1.0])
    ),
    "graph_from_edges(u) float": lambda: graph_from_edges(
        2, torch.tensor([0.0]), torch.tensor([1.0]), torch.tensor([1.0])
    ),
    "graph_from_edges(v) shape": lambda: graph_from_edges(
        2, torch.tensor([0, 1]), torch.tensor([1]), torch.tensor([1.0])
    ),
    "graph_from_edges(weight) NaN": lambda: graph_from_edges(
        2, torch.tensor([0]), torch.tensor([1]), torch.tensor([math.nan])
    ),
    "shortest_paths(sources)": lambda: shortest_paths(G, torch.tensor([[7]])),
    "shortest_paths(sources) dense": lambda: shortest_paths(G, torch.tensor([[7]]), mode="dense"),
    "shortest_paths(source_cost)": lambda: shortest_paths(G, torch.tensor([[0]]), [[0.0]]),
    "shortest_paths(targets)": lambda: shortest_paths(
        G, torch.tensor([[0]]), targets=torch.tensor([[[9]]])
    ),
    "shortest_paths(vertex_group)": lambda: shortest_paths(
        G, torch.tensor([[0]]), targets=torch.tensor([[[2]]]), vertex_group=torch.tensor([0, 5, 0])
    ),
    "shortest_paths(heuristic)": lambda: shortest_paths(
        G, torch.tensor([[0]]), targets=torch.tensor([[[2]]]), heuristic=torch.zeros(5)
    ),
    "shortest_paths(delta)": lambda: shortest_paths(G, torch.tensor([[0]]), delta="x"),
    "shortest_paths(max_pairs)": lambda: shortest_paths(G, torch.tensor([[0]]), max_pairs=0),
    "shortest_paths(max_sweeps)": lambda: shortest_paths(G, torch.tensor([[0]]), max_sweeps="x"),
    "shortest_paths(graph)": lambda: shortest_paths("g", torch.tensor([[0]])),
    "shortest_paths(graph).indptr": lambda: shortest_paths(
        Graph(torch.tensor([0, 5, 5, 5]), G.src, G.dst, G.weight, G.edge_id), torch.tensor([[0]])
    ),
    "shortest_paths(graph).weight": lambda: shortest_paths(
        G._replace(weight=-G.weight), torch.tensor([[0]])
    ),
    "extract_paths(rows)": lambda: extract_paths(
        G, torch.full((1, 3), -1), torch.tensor([5]), torch.tensor([2])
    ),
    "extract_paths(ends)": lambda: extract_paths(
        G, torch.full((1, 3), -1), torch.tensor([0]), torch.tensor([9])
    ),
    "extract_paths(pred)": lambda: extract_paths(
        G, torch.full((1, 3), 7), torch.tensor([0]), torch.tensor([2])
    ),
    "check_motions(resolution) 0": lambda: check_motions(SQUARE, ALL, Q0, Q1, 0.0),
    "check_motions(resolution) NaN": lambda: check_motions(SQUARE, ALL, Q0, Q1, math.nan),
    "check_motions(q1)": lambda: check_motions(SQUARE, ALL, Q0, Q1[:2], 0.1),
    "check_motions(q0) NaN": lambda: check_motions(SQUARE, ALL, Q0 * math.nan, Q1, 0.1),
    "check_motions(q0) list": lambda: check_motions(SQUARE, ALL, [[0, 0]], [[1, 1]], 0.1),
    "check_motions(batch_size)": lambda: check_motions(SQUARE, ALL, Q0, Q1, 0.1, batch_size=0),
    "interpolate_path(resolution)": lambda: interpolate_path(SQUARE, PATH, LENGTHS, 0.0),
    "interpolate_path(resolution) fine": lambda: interpolate_path(SQUARE, PATH, LENGTHS, 1e-9),
    "interpolate_path(lengths)": lambda: interpolate_path(SQUARE, PATH, torch.tensor([9, 3]), 0.1),
    "interpolate_path(lengths) float": lambda: interpolate_path(
        SQUARE, PATH, torch.tensor([5.0, 3.0]), 0.1
    ),
    "interpolate_path(path)": lambda: interpolate_path(SQUARE, PATH * math.nan, LENGTHS, 0.1),
    "shortcut_paths(lengths)": lambda: shortcut_paths(SQUARE, ALL, PATH, torch.tensor([9, 3]), 0.1),
    "shortcut_paths(path) rank": lambda: shortcut_paths(SQUARE, ALL, PATH[0], LENGTHS, 0.1),
    "shortcut_paths(path) dof": lambda: shortcut_paths(
        SQUARE, ALL, torch.rand(2, 5, 3), LENGTHS, 0.1
    ),
    "shortcut_paths(rounds)": lambda: shortcut_paths(SQUARE, ALL, PATH, LENGTHS, 0.1, rounds=-1),
    "PRMConfig(k)": lambda: PRMConfig(k=2**70),
    "PRMConfig(num_samples)": lambda: PRMConfig(num_samples=2**70),
    "PRMConfig(resolution)": lambda: PRMConfig(resolution=math.inf),
    "PRMConfig(time_limit)": lambda: PRMConfig(time_limit=math.inf),
    "PRMConfig(witness_penalty)": lambda: PRMConfig(witness_penalty=math.inf),
    "PRMConfig(shortcut_rounds)": lambda: PRMConfig(shortcut_rounds=2**40),
    "PRM.build(num_samples)": lambda: PRM(ALL, CFG, space=SQUARE).build(2**70),
    "PRM.to": lambda: PRM(ALL, CFG, space=SQUARE).to("nodevice"),
    "plan_batch(problems[0].start)": lambda: plan_batch(
        [SimpleNamespace(robot=None, world=None, start="ab", goal=[0.0, 0.0])], space=SQUARE
    ),
    "plan_batch(problems": lambda: plan_batch([object()], space=SQUARE),
    "plan_batch(space)": lambda: plan_batch(ALL, torch.zeros(1, 2), torch.zeros(1, 2), space="x"),
    "space_from_robot(robot)": lambda: space_from_robot(SimpleNamespace(lower=torch.zeros(2))),
    "space_from_robot(robot) of a PRM checker": lambda: PRM(
        SimpleNamespace(is_valid=ALL, robot=5), CFG
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_arguments_raise_input_errors_naming_them(case):
    with pytest.raises(InputError) as info:
        CASES[case]()
    named = case.split(" ")[0]
    assert named.rstrip(":") in str(info.value) or named in str(info.value)
