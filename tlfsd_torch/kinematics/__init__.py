"""UR5e kinematics: Cartesian reproductions -> continuous, timed joint trajectories.

Needs the ``kinematics`` extra (pytorch-kinematics).

>>> from tlfsd_torch.kinematics import UR5e, time_parameterize
>>> robot = UR5e(base_frame="base")                      # doctest: +SKIP
>>> res = robot.trajectory_ik(X)                          # X: (T, 3) or (B, T, 3) metres; tool down
>>> traj = time_parameterize(res.joints, max_velocity=0.5 * math.pi)
>>> frames = traj.to_lerobot_frames(fps=30)              # observation.state / action / timestamp

Frame conventions are documented in :mod:`tlfsd_torch.kinematics.ur5e` and in ``ur5e.urdf``.
"""

from .exceptions import (
    DiscontinuityError,
    IKError,
    JointLimitError,
    KinematicsError,
    UnreachableError,
    VelocityLimitError,
)
from .timing import UR5E_MAX_JOINT_VELOCITY, JointTrajectory, time_parameterize
from .ur5e import (
    HOME,
    JOINT_NAMES,
    UR5E_DH,
    IKResult,
    IKStatus,
    UR5e,
    dh_transform,
    rotation_angle,
    tool_down,
    urdf_text,
)

__all__ = [
    "UR5e",
    "IKResult",
    "IKStatus",
    "JointTrajectory",
    "time_parameterize",
    "tool_down",
    "urdf_text",
    "dh_transform",
    "rotation_angle",
    "UR5E_DH",
    "UR5E_MAX_JOINT_VELOCITY",
    "JOINT_NAMES",
    "HOME",
    "KinematicsError",
    "IKError",
    "UnreachableError",
    "JointLimitError",
    "DiscontinuityError",
    "VelocityLimitError",
]
