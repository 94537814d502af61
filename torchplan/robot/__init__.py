"""Robot models for batched collision checking: kinematics parsed by pytorch-kinematics, a sphere
approximation of every link, and the sphere pairs to test for self-collision.

::

    from torchplan.robot import Robot

    robot = Robot.from_urdf("panda.urdf", spheres="auto", srdf="panda.srdf")
    robot = Robot.builtin("panda")                       # ships with the package
    body = Robot.free_flyer(mesh, bounds)                # q = (x, y, z, yaw, pitch, roll)
    spheres = robot.spheres(q)                           # (B, dof) -> (B, S, 4) world (x, y, z, r)

Sphere models come from a spherized URDF, a cuRobo-layout YAML, or the conservative fitter
(:func:`fit_spheres`, also ``torchplan spherize``), whose spheres provably contain every point
of a link's collision surface up to a stated tolerance.
"""

from torchplan.errors import MeshError, SphereSpecError, UnknownLinkError, URDFError
from torchplan.robot._fit import (
    FitLengths,
    SphereFit,
    SphereFitConfig,
    SphereReport,
    evaluate_spheres,
    fit_lengths,
    fit_spheres,
)
from torchplan.robot._lever_arms import SphereLeverArms
from torchplan.robot._robot import Robot
from torchplan.robot._self_collision import SelfCollisionPairs
from torchplan.robot._spheres import read_sphere_file, write_sphere_yaml

__all__ = [
    "FitLengths",
    "MeshError",
    "Robot",
    "SelfCollisionPairs",
    "SphereFit",
    "SphereFitConfig",
    "SphereLeverArms",
    "SphereReport",
    "SphereSpecError",
    "URDFError",
    "UnknownLinkError",
    "evaluate_spheres",
    "fit_lengths",
    "fit_spheres",
    "read_sphere_file",
    "write_sphere_yaml",
]
