"""Collision checking of sphere robots against worlds: validity, clearance, motions; batched.

checker = CollisionChecker(robot, world, margin=0.0, self_collision=True)
checker.is_valid(q)                       # (B, dof) -> (B,) bool
checker.distance(q)                       # (B,) signed clearance, differentiable
checker.is_motion_valid(q0, q1, 0.05)     # (E, dof) x 2 -> (E,) bool
checker.check_motion(q0, q1, 0.05)        # MotionCheck(valid, free_fraction)
"""

from torchplan.collision._broadphase import link_sphere_groups
from torchplan.collision._checker import CheckerConfig, CollisionChecker, MotionCheck

__all__ = ["CheckerConfig", "CollisionChecker", "MotionCheck", "link_sphere_groups"]
