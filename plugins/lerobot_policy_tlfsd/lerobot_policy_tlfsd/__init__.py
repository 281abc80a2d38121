"""LeRobot policy plugin: TLFSD (``tlfsd_torch``) as LeRobot policy type ``"tlfsd"``.

LeRobot's command lines import every installed distribution whose name starts with
``lerobot_policy_`` (``lerobot.utils.import_utils.register_third_party_plugins``). Importing this
module imports :mod:`tlfsd_torch.policies.lerobot_policy`, which registers ``TLFSDLeRobotConfig`` with
``PreTrainedConfig.register_subclass("tlfsd")``. LeRobot's factory then finds the rest in the config
class's own module by its naming convention: ``get_policy_class("tlfsd")`` -> ``TLFSDLeRobotPolicy``
(``TLFSDLeRobotConfig`` minus ``Config`` plus ``Policy``), ``make_pre_post_processors`` ->
``make_tlfsd_pre_post_processors`` (or the processors saved next to a checkpoint).

So ``lerobot-eval --policy.path=DIR`` loads a checkpoint written by
``python -m tlfsd_torch fit ... --policy-out DIR`` (or ``TLFSDLeRobotPolicy.save_pretrained``).
TLFSD is fitted in closed form, not trained: ``--policy.type=tlfsd`` without a path builds an
unfitted model, and ``lerobot-train`` does not apply.
"""

from __future__ import annotations

from tlfsd_torch.policies.lerobot_policy import (
    NotTrainableError,
    TLFSDLeRobotConfig,
    TLFSDLeRobotPolicy,
    make_tlfsd_pre_post_processors,
)

__all__ = ["TLFSDLeRobotConfig", "TLFSDLeRobotPolicy", "make_tlfsd_pre_post_processors", "NotTrainableError"]
