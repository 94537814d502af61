"""Robot models for batched collision checking: kinematics (pytorch-kinematics), spheres,
self-collision pairs.

::

    robot = Robot.from_urdf("panda.urdf", spheres="auto", srdf="panda.srdf")
    robot = Robot.builtin("panda")
    spheres = robot.spheres(q)          # q: (B, dof) -> (B, S, 4) world (x, y, z, r)
"""

from torchplan.robot._errors import MeshError, SphereSpecError, UnknownLinkError, URDFError
from torchplan.robot._robot import Robot

__all__ = ["MeshError", "Robot", "SphereSpecError", "URDFError", "UnknownLinkError"]
