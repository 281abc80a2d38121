"""UR5e kinematics: Cartesian reproductions -> continuous, timed joint trajectories.

Needs the ``kinematics`` extra (pytorch-kinematics).

>>> from tlfsd_torch.kinematics import UR5e, time_parameterize
>>> robot = UR5e(base_frame="base")                      # doctest: +SKIP
>>> res = robot.trajectory_ik(X)                          # X: (T, 3) or (B, T, 3) metres; tool down
>>> traj = time_parameterize(res.joints, max_velocity=0.5 * math.pi)
>>> frames = traj.to_lerobot_frames(fps=30)              # observation.state / action / timestamp

Frame conventions are documented in :mod:`tlfsd_torch.kinematics.ur5e` and in ``ur5e.urdf``.
"""

# The public names are those of the submodules' own ``__all__`` (listed once, there).
from . import exceptions, timing, ur5e
from .exceptions import *  # noqa: F403
from .timing import *  # noqa: F403
from .ur5e import *  # noqa: F403

__all__ = ur5e.__all__ + timing.__all__ + exceptions.__all__
