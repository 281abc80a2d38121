"""LeRobot datasets (v3.0 format): the loader and the exporter, in :mod:`tlfsd_torch.datasets.load`."""

from .load import *  # noqa: F403
from .load import LEROBOT_HINT as LEROBOT_HINT
from .load import __all__ as __all__
