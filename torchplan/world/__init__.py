"""Obstacle worlds: primitives (exact), meshes (exact or distance grids), point clouds (distance
grids), MoveIt scenes.

world = World(cuboids=[[0.5, 0, 0.2, 0, 0, 0, 1, 0.3, 0.3, 0.4]])   # one box
world = World.from_moveit_scene("scene0001.yaml")
world = World(meshes=[scene], mesh_mode="exact")   # closest points on a BVH (the mesh extra)
world.distance(points)                     # (..., 3) -> (...,), negative inside
worlds = World.stack([w1, w2])             # distance((2, ..., 3)) -> (2, ...)
"""

from torchplan.world._mesh import warp_available
from torchplan.world._moveit import (
    MotionPlanRequest,
    SceneError,
    read_motion_plan_request,
    read_planning_scene,
)
from torchplan.world._world import MESH_MODES, World

__all__ = [
    "MESH_MODES",
    "MotionPlanRequest",
    "SceneError",
    "World",
    "read_motion_plan_request",
    "read_planning_scene",
    "warp_available",
]
