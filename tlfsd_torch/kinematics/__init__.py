"""UR5e kinematics: Cartesian reproductions -> continuous, timed joint trajectories.

Needs the ``kinematics`` extra (pytorch-kinematics).

>>> from tlfsd_torch.kinematics import UR5e, time_parameterize
>>> robot = UR5e(base_frame="base")                      # doctest: +SKIP
>>> res = robot.trajectory_ik(X)                          # X: (T, 3) or (B, T, 3) metres; tool down
>>> traj = time_parameterize(res.joints, max_velocity=0.5 * math.pi)
>>> frames = traj.to_lerobot_frames(fps=30)              # observation.state / action / timestamp

Frame conventions are documented in :mod:`tlfsd_torch.kinematics.ur5e` and in ``ur5e.urdf``.

:mod:`.ur5e`
    :class:`UR5e`: FK, Jacobian, the eight closed-form IK solutions and the trajectory IK.
:mod:`.result`
    :class:`IKStatus`, :class:`IKResult` and the error a failed result raises.
:mod:`.description`
    The DH table, joint names, home pose, the shipped URDF and the pytorch-kinematics chain built from it.
:mod:`.transforms`
    The DH step, rigid inverse, rotation angle and tool-down orientation.
:mod:`.branches`
    The closed-form IK's two steps, the branch continuation along a trajectory and the status codes.
:mod:`.timing`
    Time parameterisation of joint paths.
:mod:`.exceptions`
    The exception classes.
"""

# The public names are those of the submodules' own ``__all__`` (listed once, there); branches is internal.
from . import description, exceptions, result, timing, transforms, ur5e
from .description import *  # noqa: F403
from .exceptions import *  # noqa: F403
from .result import *  # noqa: F403
from .timing import *  # noqa: F403
from .transforms import *  # noqa: F403
from .ur5e import *  # noqa: F403

__all__ = (ur5e.__all__ + result.__all__ + description.__all__ + transforms.__all__ + timing.__all__
           + exceptions.__all__)
