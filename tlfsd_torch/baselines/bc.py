"""Behaviour cloning with a small MLP: the neural baseline of the benchmarks (:mod:`benchmarks.bench_metaworld`).

A reactive policy ``a = f(o)`` fitted by mean squared error on (observation features, action)
pairs from the successful demonstrations only: it learns nothing from failures, like most
behaviour cloning. Outputs pass through ``tanh`` because actions live in ``[-1, 1]``.

Why by hand and not a LeRobot policy: LeRobot's ACT and diffusion policies want images or an
``observation.environment_state`` and a few minutes of ``lerobot-train`` per task (see
``examples/train_on_tlfsd_data.py``); for a state-based benchmark with a handful of
demonstrations, a two-layer MLP fitted in seconds is the usual behaviour-cloning baseline.

>>> bc = MLPPolicy(seed=0).fit(X, Y)        # X (N, d), Y (N, m) in [-1, 1]   # doctest: +SKIP
>>> a = bc.predict(x)                       # (m,) or (B, m)                   # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from ..errors import DimensionMismatchError, InputError, NonFiniteInputError

__all__ = ["MLPPolicy"]


class MLPPolicy(nn.Module):
    """An MLP from observation features ``(d,)`` to actions ``(m,)`` in ``[-1, 1]``, fitted by MSE.

    Parameters
    ----------
    hidden : sequence of int
        Hidden layer widths (ReLU).
    steps : int
        Adam steps (mini-batches of ``batch_size`` pairs, drawn with the seeded generator).
    lr, weight_decay : float
    batch_size : int
    seed : int
        Seeds the initial weights and the mini-batches: the same data and seed give the same policy.
    dtype, device
        Of the weights (float64 by default, like the rest of the library).
    """

    def __init__(self, hidden: Sequence[int] = (256, 256), *, steps: int = 3000, lr: float = 1e-3,
                 weight_decay: float = 0.0, batch_size: int = 256, seed: int = 0,
                 dtype: torch.dtype = torch.float64, device: torch.device | str | None = None):
        super().__init__()
        if not hidden or any(int(h) < 1 for h in hidden):
            raise InputError(f"hidden must be positive layer widths, got {hidden!r}")
        if steps < 1 or batch_size < 1 or lr <= 0 or weight_decay < 0:
            raise InputError(f"need steps, batch_size >= 1, lr > 0, weight_decay >= 0; got {steps}, {batch_size}, "
                             f"{lr}, {weight_decay}")
        self.hidden = tuple(int(h) for h in hidden)
        self.steps, self.lr, self.weight_decay, self.batch_size, self.seed = steps, lr, weight_decay, batch_size, seed
        self.factory = {"dtype": dtype, "device": device}
        self.net: nn.Sequential | None = None
        self.register_buffer("x_mean", torch.zeros(0, **self.factory))
        self.register_buffer("x_scale", torch.ones(0, **self.factory))
        self.loss_: float | None = None

    def _build(self, d: int, m: int, gen: torch.Generator) -> nn.Sequential:
        layers: list[nn.Module] = []
        widths = (d, *self.hidden)
        for a, b in zip(widths[:-1], widths[1:], strict=True):
            layers += [nn.Linear(a, b, **self.factory), nn.ReLU()]
        layers.append(nn.Linear(widths[-1], m, **self.factory))
        net = nn.Sequential(*layers)
        with torch.no_grad():  # seeded init (nn.Linear's default draws from the global generator)
            for lin in net:
                if isinstance(lin, nn.Linear):
                    bound = 1.0 / np.sqrt(lin.in_features)  # PyTorch's default bounds
                    lin.weight.uniform_(-bound, bound, generator=gen)
                    lin.bias.uniform_(-bound, bound, generator=gen)
        return net

    def fit(self, X: Any, Y: Any) -> MLPPolicy:
        """Fit on pairs ``X (N, d)`` (features) and ``Y (N, m)`` (actions in ``[-1, 1]``).

        Returns
        -------
        MLPPolicy
            ``self``; ``loss_`` holds the final training MSE.
        """
        X = torch.as_tensor(np.asarray(X), **self.factory)
        Y = torch.as_tensor(np.asarray(Y), **self.factory)
        if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0] or X.shape[0] < 1:
            raise DimensionMismatchError(f"need X (N, d) and Y (N, m) with the same N >= 1, got {tuple(X.shape)}, "
                                         f"{tuple(Y.shape)}")
        if not (torch.isfinite(X).all() and torch.isfinite(Y).all()):
            raise NonFiniteInputError("X and Y must be finite")
        gen = torch.Generator(device=X.device).manual_seed(self.seed)
        self.x_mean = X.mean(0)
        self.x_scale = X.std(0, unbiased=False).clamp_min(1e-6)
        self.net = self._build(X.shape[1], Y.shape[1], gen)
        Xn, Yc = (X - self.x_mean) / self.x_scale, Y.clamp(-1.0, 1.0)
        opt = torch.optim.Adam(self.net.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        n = X.shape[0]
        for _ in range(self.steps):
            idx = torch.randint(n, (min(self.batch_size, n),), generator=gen, device=X.device)
            loss = torch.mean((torch.tanh(self.net(Xn[idx])) - Yc[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            self.loss_ = float(torch.mean((torch.tanh(self.net(Xn)) - Yc) ** 2))
        return self

    def forward(self, x: Tensor) -> Tensor:
        if self.net is None:
            raise RuntimeError("MLPPolicy is not fitted: call fit(X, Y) first")
        return torch.tanh(self.net((x - self.x_mean) / self.x_scale))

    @torch.no_grad()
    def predict(self, x: Any) -> np.ndarray:
        """Actions for features ``(d,)`` or ``(B, d)``: ``(m,)`` or ``(B, m)``, numpy float64."""
        if self.net is None:
            raise RuntimeError("MLPPolicy is not fitted: call fit(X, Y) first")
        t = torch.as_tensor(np.asarray(x), **self.factory)
        if t.shape[-1] != self.x_mean.shape[0]:
            raise DimensionMismatchError(f"features have {t.shape[-1]} entries; the policy was fitted on "
                                         f"{self.x_mean.shape[0]}")
        return self(t).cpu().numpy().astype(np.float64)
