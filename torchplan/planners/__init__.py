"""Planners: configuration spaces, roadmap graphs and batched search, PRM and lazy PRM.

Public API::

    import torchplan as tp
    from torchplan.planners import BoxSpace, SE3Space

    prm = tp.PRM(checker, tp.PRMConfig(num_samples=20_000, k=15, lazy=True, seed=0))
    prm = tp.PRM(validity_fn, space=BoxSpace(lower, upper))     # any (B, dof) -> (B,) bool
    result = prm.plan(start, goal)       # (dof,) or (B, dof) -> PlanResult
    result.info["certified"]             # motions proven free (PRMConfig.certify, a checker)
    results = tp.plan_batch(validity_pbd, starts, goals, space=space)   # P worlds at once
"""

from torchplan.planners.certify import MotionCertifier, motion_bound
from torchplan.planners.graph import (
    Graph,
    GraphSearch,
    SearchResult,
    extract_paths,
    graph_from_edges,
    shortest_paths,
)
from torchplan.planners.local import check_motions, interpolate_path, path_cost, shortcut_paths
from torchplan.planners.prm import PRM, PlanResult, PlanStatus, PRMConfig, plan_batch
from torchplan.planners.sampling import hash_uniform
from torchplan.planners.space import BoxSpace, ConfigSpace, SE3Space, space_from_robot

__all__ = [
    "PRM",
    "BoxSpace",
    "ConfigSpace",
    "Graph",
    "GraphSearch",
    "MotionCertifier",
    "PRMConfig",
    "PlanResult",
    "PlanStatus",
    "SE3Space",
    "SearchResult",
    "check_motions",
    "extract_paths",
    "graph_from_edges",
    "hash_uniform",
    "interpolate_path",
    "motion_bound",
    "path_cost",
    "plan_batch",
    "shortcut_paths",
    "shortest_paths",
    "space_from_robot",
]
