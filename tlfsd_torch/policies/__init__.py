"""A fitted model as a policy.

:mod:`.reaching`
    :class:`TLFSDPolicy` / :class:`VectorTLFSDPolicy` follow a reproduction in the reaching
    environments (:mod:`tlfsd_torch.envs`), :func:`evaluate_policy` runs episodes, and
    :func:`refine_in_env` refines a model with an environment's success test as the label.
:mod:`.lerobot_policy`
    TLFSD as a LeRobot ``PreTrainedPolicy`` (type ``"tlfsd"``); needs ``lerobot`` and is not
    imported here.
"""

from . import reaching
from .reaching import *  # noqa: F403  (reaching.__all__)

__all__ = list(reaching.__all__)
