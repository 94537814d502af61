"""Exact mesh collision by FCL (python-fcl): the oracle the sphere checker is measured against.

Needs python-fcl (the ``test`` and ``bench`` extras). Link meshes and world meshes become BVH
models, boxes and cylinders exact FCL primitives; one configuration is checked at a time, so it
is slow and meant for tests and benchmarks, not planning. FCL reports contact of surfaces: a
link mesh wholly inside a world mesh (or the reverse) does not collide for it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["MeshOracle"]


class MeshOracle:
    """Exact mesh collision of a robot with worlds of boxes, cylinders and meshes, and with
    itself, by FCL.

    robot: a ``torchplan.Robot`` with ``collision_meshes`` and ``forward_kinematics``; the link
    pairs checked for self-collision are those of ``robot.self_collision_pairs``.
    link_meshes: ``{link name: trimesh.Trimesh in the link frame}`` replacing the robot's own
    collision meshes (the body mesh of a free flyer made from spheres; meshes for robots that
    ship spheres only, such as ``Robot.builtin``).
    """

    def __init__(self, robot, link_meshes: dict | None = None) -> None:
        import fcl

        self._fcl = fcl
        self.robot = robot.to(dtype=torch.float64)
        meshes = dict(self.robot.collision_meshes if link_meshes is None else link_meshes)
        names = self.robot.link_names
        unknown = [n for n in meshes if n not in names]
        if unknown:
            from torchplan.errors import InputError

            raise InputError(
                f"MeshOracle(link_meshes): unknown links {unknown}; the robot has {names}"
            )
        self.link_index = [names.index(n) for n in meshes]
        self.objects = [
            fcl.CollisionObject(_bvh(fcl, mesh), fcl.Transform()) for mesh in meshes.values()
        ]
        self.manager = fcl.DynamicAABBTreeCollisionManager()
        self.manager.registerObjects(self.objects)
        self.manager.setup()
        sphere_links = self.robot.sphere_links.cpu()
        pairs = self.robot.self_collision_pairs.cpu()
        link_pairs = {tuple(sorted(p)) for p in sphere_links[pairs].tolist()}
        slot = {link: i for i, link in enumerate(self.link_index)}
        self.self_pairs = sorted(
            (slot[a], slot[b]) for a, b in link_pairs if a in slot and b in slot
        )
        self.world = None

    def set_world(
        self,
        cuboids: np.ndarray | None = None,
        cylinders: np.ndarray | None = None,
        shrink: float = 0.0,
        meshes=None,
    ) -> None:
        """Obstacles as packed rows (see ``World``), each shrunk by ``shrink`` m per face, and
        triangle meshes (``trimesh.Trimesh`` in the world frame, as ``World.meshes[0]``; not
        shrunk)."""
        fcl = self._fcl
        objects = [fcl.CollisionObject(_bvh(fcl, m), fcl.Transform()) for m in meshes or []]
        cuboids = np.zeros((0, 10)) if cuboids is None else cuboids
        cylinders = np.zeros((0, 9)) if cylinders is None else cylinders
        for row in np.asarray(cuboids, float).reshape(-1, 10):
            size = np.maximum(row[7:10] - 2 * shrink, 1e-9)
            objects.append(fcl.CollisionObject(fcl.Box(*size), _transform(fcl, row)))
        for row in np.asarray(cylinders, float).reshape(-1, 9):
            length, radius = max(row[7] - 2 * shrink, 1e-9), max(row[8] - shrink, 1e-9)
            objects.append(fcl.CollisionObject(fcl.Cylinder(radius, length), _transform(fcl, row)))
        manager = fcl.DynamicAABBTreeCollisionManager()
        manager.registerObjects(objects)
        manager.setup()
        self.world, self._world_objects = manager, objects

    def check(self, q: torch.Tensor, world: bool = True, self_collision: bool = True):
        """(B, dof) -> (world hit (B,), self hit (B,)) numpy bool arrays, one config at a time."""
        fcl = self._fcl
        frames = self.robot.forward_kinematics(q.to(torch.float64).cpu())[:, self.link_index]
        frames = frames.numpy()
        world_hit = np.zeros(len(frames), bool)
        self_hit = np.zeros(len(frames), bool)
        request = fcl.CollisionRequest()
        for i, poses in enumerate(frames):
            for obj, pose in zip(self.objects, poses):
                obj.setTransform(fcl.Transform(pose[:3, :3], pose[:3, 3]))
            if world and self.world is not None:
                self.manager.update()
                data = fcl.CollisionData(request=request)
                self.world.collide(self.manager, data, fcl.defaultCollisionCallback)
                world_hit[i] = data.result.is_collision
            if self_collision:
                for a, b in self.self_pairs:
                    if fcl.collide(
                        self.objects[a], self.objects[b], request, fcl.CollisionResult()
                    ):
                        self_hit[i] = True
                        break
        return world_hit, self_hit

    def distance(self, q: torch.Tensor, world: bool = True, self_collision: bool = True):
        """(B, dof) -> (B,) numpy float64: the smallest distance between a link mesh and an
        obstacle or between the meshes of a checked link pair, one pair at a time (only
        meaningful for collision-free configurations: FCL reports contact as <= 0)."""
        fcl = self._fcl
        frames = self.robot.forward_kinematics(q.to(torch.float64).cpu())[:, self.link_index]
        frames = frames.numpy()
        out = np.full(len(frames), np.inf)
        request = fcl.DistanceRequest()
        obstacles: list[Any] = self._world_objects if world and self.world is not None else []
        for i, poses in enumerate(frames):
            for obj, pose in zip(self.objects, poses):
                obj.setTransform(fcl.Transform(pose[:3, :3], pose[:3, 3]))
            pairs = [(o, w) for o in self.objects for w in obstacles]
            if self_collision:
                pairs += [(self.objects[a], self.objects[b]) for a, b in self.self_pairs]
            for a, b in pairs:
                d = fcl.distance(a, b, request, fcl.DistanceResult())
                out[i] = min(out[i], d)
        return out


def _bvh(fcl, mesh):
    """An FCL BVH model (OBB-RSS) of a triangle mesh."""
    model = fcl.BVHModel()
    model.beginModel(len(mesh.vertices), len(mesh.faces))
    model.addSubModel(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32))
    model.endModel()
    return model


def _transform(fcl, row: np.ndarray):
    from torchplan._rotations import quat_xyzw_to_matrix

    rot = quat_xyzw_to_matrix(torch.as_tensor(row[3:7])).numpy()
    return fcl.Transform(rot, row[:3])
