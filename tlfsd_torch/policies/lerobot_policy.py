"""TLFSD as a LeRobot policy (``lerobot.policies.pretrained.PreTrainedPolicy``), type ``"tlfsd"``.

Importing this module needs ``lerobot`` (``import tlfsd_torch`` does not import it). It registers
:class:`TLFSDLeRobotConfig` with ``PreTrainedConfig.register_subclass("tlfsd")``; LeRobot's
factory finds :class:`TLFSDLeRobotPolicy` and :func:`make_tlfsd_pre_post_processors` in this same
module by its naming convention (``get_policy_class("tlfsd")``, ``make_pre_post_processors``).

The fitted model is a submodule, :attr:`TLFSDLeRobotPolicy.model`, whose fitted state lives in its
own registered buffers (``model.successful``, ``model.cartesian__successful__mean``, ...); the
config records the model's JSON hyper-parameters (and, for inspection, the state's shapes and
dtypes). So ``save_pretrained`` writes ``config.json`` + ``model.safetensors`` and
``from_pretrained`` rebuilds exactly the same model: the unfitted ``TLFSD`` allocates its buffers
from the file's shapes while the state dict loads (no refit). Files written before the model was a
submodule (keys ``fitted__...``) load too. ``save_pretrained`` also writes the pre/post-processor
pipelines, so ``lerobot-eval --policy.path=DIR`` finds them.

``select_action`` takes a LeRobot observation batch: ``observation.state`` ``(B, n)`` (the
planning state, e.g. an env's ``agent_pos``) and, when present, ``observation.phase`` ``(B, 1)``
(step / horizon); it plans every sub-environment that starts an episode (phase 0) in one batched
``reproduce`` call and returns the next targets ``(B, n)`` (float64, the env's units). Without a
phase it counts steps since :meth:`reset`. Normalisation is the identity: TLFSD's defaults are
scale-free and it plans in the data's units.

>>> policy = TLFSDLeRobotPolicy.from_demonstrations(ok, bad, goal=env.unwrapped.goal, horizon=50)  # doctest: +SKIP
>>> policy.save_pretrained("out/tlfsd_policy")                                                   # doctest: +SKIP
>>> policy = TLFSDLeRobotPolicy.from_pretrained("out/tlfsd_policy")                              # doctest: +SKIP
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    RenameObservationsProcessorStep,
    make_policy_processor_pipelines,
)
from torch import Tensor, nn

from ..config import TLFSDConfig
from ..errors import DimensionMismatchError, InputError, TLFSDError
from ..model import TLFSD
from .reaching import VectorTLFSDPolicy, plan_action

__all__ = ["TLFSDLeRobotConfig", "TLFSDLeRobotPolicy", "make_tlfsd_pre_post_processors", "NotTrainableError"]

_LEGACY_PREFIX = "fitted__"  # buffer names of the policy's own copies, before the model was a submodule


class NotTrainableError(TLFSDError, NotImplementedError):
    """TLFSD is fitted in closed form (``from_demonstrations`` / ``from_dataset``), not by gradient steps."""


def _rename_legacy_keys(module: nn.Module, state_dict: dict, prefix: str, *args: Any) -> None:
    """``fitted__{key with __}`` -> ``model.{key with __}`` (a load-state-dict pre-hook)."""
    old = prefix + _LEGACY_PREFIX
    for k in [k for k in state_dict if k.startswith(old)]:
        state_dict[prefix + "model." + k[len(old):]] = state_dict.pop(k)


@PreTrainedConfig.register_subclass("tlfsd")
@dataclass
class TLFSDLeRobotConfig(PreTrainedConfig):
    """Configuration of :class:`TLFSDLeRobotPolicy`: everything that fixes the buffers and the plan.

    Attributes
    ----------
    n_points : int
        Points ``T`` of a plan (the model's ``n_points``).
    n_dims : int
        Planning-state size ``n`` (``observation.state`` and ``action``).
    horizon : int
        Env steps of the nominal motion ``H`` (``T - 1`` lines phases up).
    goal : list of float
        The goal state (``n`` values, env units) pinned at the plan's last point.
    replan_every : int, optional
        Re-plan from the current state every this many steps.
    state_key, phase_key : str
        Batch keys of the state and of the phase (``phase_key=""``: count steps instead).
    model_hparams : str
        JSON of :meth:`TLFSD.hyperparameters` (``"{}"``: ``TLFSD(n_points=n_points)``).
    state_shapes : dict of str to list of int
        Shape of every fitted-state tensor (recorded for inspection: loading allocates from the file).
    state_dtypes : dict of str to str
        Their dtypes (``"float64"``, ``"bool"``, ``"int64"``).
    """

    n_points: int = 51
    n_dims: int = 2
    horizon: int = 50
    goal: list[float] = field(default_factory=list)
    replan_every: int | None = None
    state_key: str = "observation.state"
    phase_key: str = "observation.phase"
    model_hparams: str = "{}"
    state_shapes: dict[str, list[int]] = field(default_factory=dict)
    state_dtypes: dict[str, str] = field(default_factory=dict)
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"STATE": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY,
                                 "ENV": NormalizationMode.IDENTITY, "VISUAL": NormalizationMode.IDENTITY})

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.goal and len(self.goal) != self.n_dims:
            raise DimensionMismatchError(f"goal has {len(self.goal)} values; n_dims={self.n_dims}")
        if self.n_points < 3 or self.horizon < 1:
            raise InputError(f"n_points must be >= 3 and horizon >= 1, got {self.n_points}, {self.horizon}")
        if not self.input_features:
            self.input_features = {self.state_key: PolicyFeature(FeatureType.STATE, (self.n_dims,))}
            if self.phase_key:
                self.input_features[self.phase_key] = PolicyFeature(FeatureType.STATE, (1,))
        if not self.output_features:
            self.output_features = {"action": PolicyFeature(FeatureType.ACTION, (self.n_dims,))}

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=0.0)  # nothing to train; LeRobot's config API asks for one

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        st = (self.input_features or {}).get(self.state_key)
        if st is None or tuple(st.shape) != (self.n_dims,):
            raise DimensionMismatchError(f"input feature {self.state_key!r} must have shape ({self.n_dims},), "
                                         f"got {None if st is None else tuple(st.shape)}")
        act = (self.output_features or {}).get("action")
        if act is None or tuple(act.shape) != (self.n_dims,):
            raise DimensionMismatchError(f"output feature 'action' must have shape ({self.n_dims},)")


class TLFSDLeRobotPolicy(PreTrainedPolicy):
    """A fitted TLFSD model behind LeRobot's policy interface (see the module doc).

    Build it with :meth:`from_model`, :meth:`from_demonstrations` or :meth:`from_dataset`; load a
    saved one with ``from_pretrained``. ``TLFSDLeRobotPolicy(config)`` alone holds an unfitted
    model of the configured settings (what ``from_pretrained`` then loads the state into).

    Attributes
    ----------
    model : TLFSD
        The model, a submodule: ``.to(...)`` and state dicts carry its fitted buffers.
    """

    config_class = TLFSDLeRobotConfig
    name = "tlfsd"

    def __init__(self, config: TLFSDLeRobotConfig, **kwargs: Any):
        super().__init__(config)
        config.validate_features()
        h = json.loads(config.model_hparams) or {"n_points": config.n_points}
        dtype = getattr(torch, str(h.pop("dtype", "float64")))
        self.model = TLFSD.from_config(TLFSDConfig.from_dict(h), dtype=dtype)
        self._follower: VectorTLFSDPolicy | None = None
        self._k: np.ndarray | None = None
        self.register_load_state_dict_pre_hook(_rename_legacy_keys)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_model(cls, model: TLFSD, goal: Any, *, horizon: int | None = None, replan_every: int | None = None,
                   state_key: str = "observation.state", phase_key: str = "observation.phase",
                   device: str | None = None) -> TLFSDLeRobotPolicy:
        """Wrap a fitted :class:`TLFSD` (its fitted state is copied into the policy's model).

        Parameters
        ----------
        model : TLFSD
        goal : array-like ``(n,)``
            Goal state, env units.
        horizon : int, optional
            Env steps (default ``model.n_points - 1``).
        replan_every : int, optional
        state_key, phase_key : str
        device : str, optional
            Where the policy runs (default: LeRobot's auto-selection).
        """
        state = model.fitted_state()
        g = np.asarray(goal.detach().cpu() if isinstance(goal, Tensor) else goal, dtype=np.float64).reshape(-1)
        if g.shape[0] != model.n_dims_:
            raise DimensionMismatchError(f"goal has {g.shape[0]} values; the model plans in n={model.n_dims_}")
        cfg = TLFSDLeRobotConfig(
            n_points=model.n_points, n_dims=model.n_dims_, horizon=horizon or model.n_points - 1,
            goal=[float(v) for v in g], replan_every=replan_every, state_key=state_key, phase_key=phase_key,
            model_hparams=json.dumps(model.hyperparameters()),
            state_shapes={k: list(v.shape) for k, v in state.items()},
            state_dtypes={k: str(v.dtype).removeprefix("torch.") for k, v in state.items()},
            device=device,
        )
        policy = cls(cfg)
        policy.model.load_state_dict(model.state_dict())
        policy.to(cfg.device)
        return policy

    @classmethod
    def from_demonstrations(cls, successful: Any, failed: Any, goal: Any, *, horizon: int = 50,
                            replan_every: int | None = None, device: str | None = None,
                            **tlfsd_kwargs: Any) -> TLFSDLeRobotPolicy:
        """Fit ``TLFSD(n_points=horizon + 1, **tlfsd_kwargs)`` on labelled demos and wrap it."""
        model = TLFSD(n_points=horizon + 1, **tlfsd_kwargs).fit(successful, failed)
        return cls.from_model(model, goal, horizon=horizon, replan_every=replan_every, device=device)

    @classmethod
    def from_dataset(cls, root: str | Path, goal: Any, *, horizon: int = 50, repo_id: str | None = None,
                     feature: str = "observation.state", label: Any = "auto", replan_every: int | None = None,
                     device: str | None = None, **tlfsd_kwargs: Any) -> TLFSDLeRobotPolicy:
        """Fit on the labelled episodes of a local LeRobot dataset
        (:func:`tlfsd_torch.datasets.load_labelled_episodes`; ``label="auto"`` reads ``next.success``)."""
        from ..datasets import load_labelled_episodes

        eps = load_labelled_episodes(root, repo_id, feature=feature, label=label)
        return cls.from_demonstrations(eps.successful, eps.failed, goal, horizon=horizon,
                                       replan_every=replan_every, device=device, **tlfsd_kwargs)

    def _save_pretrained(self, save_directory: Path, **kwargs: Any) -> None:
        super()._save_pretrained(save_directory, **kwargs)  # lerobot 0.6 passes state_dict=, 0.4 and 0.7 do not
        pre, post = make_tlfsd_pre_post_processors(self.config)
        pre.save_pretrained(save_directory)
        post.save_pretrained(save_directory)

    def fitted_state(self) -> dict[str, Tensor]:
        """The model's :meth:`TLFSD.fitted_state`."""
        return self.model.fitted_state()

    # ------------------------------------------------------------------ LeRobot interface
    def get_optim_params(self) -> list:
        return []  # no trainable parameters

    def reset(self) -> None:
        """Forget the current plans (called by LeRobot's rollout before every batch of episodes)."""
        self._follower = None
        self._k = None

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict | None]:
        raise NotTrainableError("TLFSD is fitted in closed form (TLFSDLeRobotPolicy.from_demonstrations / "
                                "from_dataset), not trained by gradient steps")

    def _observations(self, batch: dict[str, Tensor]) -> dict[str, np.ndarray]:
        c = self.config
        if c.state_key not in batch:
            raise InputError(f"observation batch lacks {c.state_key!r} (has {sorted(batch)})")
        x = batch[c.state_key]
        if x.ndim == 1:
            x = x[None]
        if x.shape[-1] != c.n_dims:
            raise DimensionMismatchError(f"{c.state_key!r} has shape {tuple(x.shape)}; expected (B, {c.n_dims})")
        obs = {"state": x.detach().to(torch.float64).cpu().numpy()}
        if c.phase_key and c.phase_key in batch:
            obs["phase"] = batch[c.phase_key].detach().to(torch.float64).cpu().numpy().reshape(-1)
        return obs

    def _ensure_follower(self, obs: dict[str, np.ndarray]) -> VectorTLFSDPolicy:
        B = obs["state"].shape[0]
        f = self._follower
        # a new batch size, or plans left on another device / dtype by a .to(...): plan afresh
        if (f is None or f.plans is None or f.plans.shape[0] != B or f.plans.device != self.model.device
                or f.plans.dtype != self.model.dtype):
            c = self.config
            self._follower = VectorTLFSDPolicy(self.model, c.goal, horizon=c.horizon, replan_every=c.replan_every,
                                               state_key="state", phase_key="phase")
            self._follower.reset(obs)
        return self._follower

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """Next targets ``(B, n)`` (float64, on the policy's device) for an observation batch."""
        obs = self._observations(batch)
        f = self._ensure_follower(obs)
        a = f.act(obs)
        return torch.as_tensor(a, dtype=torch.float64, device=batch[self.config.state_key].device)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """The rest of each plan as ``(B, horizon, n)`` targets from the current step on (goal-padded).

        Does not advance the step counter; planning happens as in :meth:`select_action`.
        """
        obs = self._observations(batch)
        f = self._ensure_follower(obs)
        k = f.step_indices(obs)
        kt = torch.as_tensor(k, device=f.plans.device)
        steps = [plan_action(f.plans, kt + j, self.config.horizon) for j in range(self.config.horizon)]
        return torch.stack(steps, 1).to(batch[self.config.state_key].device)


def make_tlfsd_pre_post_processors(config: TLFSDLeRobotConfig, dataset_stats: dict | None = None):
    """LeRobot's pre/post-processor pair for ``"tlfsd"``.

    Pre: rename (none) -> add a batch dimension -> move to the policy's device. Post: to CPU.
    No normaliser: TLFSD plans in the data's own units (its defaults are scale-free), so
    ``dataset_stats`` are not needed and are ignored.
    """
    return make_policy_processor_pipelines(
        input_steps=[RenameObservationsProcessorStep(rename_map={}), AddBatchDimensionProcessorStep(),
                     DeviceProcessorStep(device=str(config.device))],
        output_steps=[DeviceProcessorStep(device="cpu")],
    )
