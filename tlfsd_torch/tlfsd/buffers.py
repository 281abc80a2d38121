"""An ``nn.Module`` whose fitted state lives in registered buffers (the base of ``TLFSD``).

The flat fitted state (:mod:`~tlfsd_torch.tlfsd.state`) is held as one buffer per tensor, named
like its key with ``__`` for the dots (``cartesian.successful.mean`` ->
``cartesian__successful__mean``). So the standard module machinery applies:

- ``.to(dtype / device)``, ``.cuda()``, ``.double()`` convert the buffers; the module's
  :attr:`~FittedModule.dtype` and :attr:`~FittedModule.device` follow them;
- ``state_dict()`` holds the fitted state; ``load_state_dict()`` into an *unfitted* module of the
  same settings allocates the buffers from the incoming shapes first (in
  ``_load_from_state_dict``, so it also works where the module is a submodule of another one);
- the typed view (:class:`~tlfsd_torch.tlfsd.state.FittedState`) and the memo
  (:class:`~tlfsd_torch.tlfsd.memo.Memo`: plans and other derived values) are dropped whenever
  the buffers change (a fit, a load, a conversion), and rebuilt on demand.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ..config import TLFSDConfig
from ..errors import InputError, NotFittedError
from .memo import Memo
from .problem import Problem
from .state import FittedState

__all__ = ["FittedModule", "buffer_name", "state_key"]


def buffer_name(key: str) -> str:
    """The buffer name of a fitted-state key (buffer names may not hold dots)."""
    return key.replace(".", "__")


def state_key(name: str) -> str:
    """Inverse of :func:`buffer_name`."""
    return name.replace("__", ".")


class FittedModule(nn.Module):
    """Settings (a :class:`~tlfsd_torch.config.TLFSDConfig`) plus a fitted state held in buffers.

    Parameters
    ----------
    config : TLFSDConfig
    dtype, device
        Of the state a later fit computes (``.to(...)`` changes both).
    """

    def __init__(self, config: TLFSDConfig, dtype: torch.dtype, device: torch.device | str | None):
        super().__init__()
        self._config = config
        self._dtype = dtype
        self._device = torch.device(device) if device is not None else torch.device("cpu")
        self._keys: tuple[str, ...] = ()  # the fitted-state keys held as buffers
        self._view: FittedState | None = None
        self._memo = Memo()

    @property
    def config(self) -> TLFSDConfig:
        """The settings (frozen)."""
        return self._config

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    @property
    def device(self) -> torch.device:
        return self._device

    @property
    def is_fitted(self) -> bool:
        return bool(self._keys)

    @property
    def plan_cache_size(self) -> int:
        """Number of values the memo keeps (plans per constraint index set and settings, and what
        they derive); 0 after a fit, a load or a conversion."""
        return len(self._memo)

    def check_fitted(self) -> None:
        """Raise :class:`~tlfsd_torch.errors.NotFittedError` unless a fit (or a load) ran."""
        if not self._keys:
            raise NotFittedError("call fit(successful=..., failed=...) before using the model")

    def fitted(self) -> FittedState:
        """The fitted state, typed (a view of the buffers, rebuilt after they change)."""
        self.check_fitted()
        if self._view is None:
            bufs = dict(self.named_buffers(recurse=False))
            self._view = FittedState.from_tensors({k: bufs[buffer_name(k)] for k in self._keys}, self._config)
        return self._view

    def fitted_state(self) -> dict[str, Tensor]:
        """The buffers under their fitted-state names (:mod:`tlfsd_torch.tlfsd.state`), detached."""
        self.check_fitted()
        bufs = dict(self.named_buffers(recurse=False))
        return {k: bufs[buffer_name(k)].detach().contiguous() for k in self._keys}

    # ------------------------------------------------------------------ fitted attributes
    def _fitted_attr(self, name: str) -> FittedState:
        if not self._keys:
            raise AttributeError(f"{name} is set by fit()")
        return self.fitted()

    successful_ = property(lambda self: self._fitted_attr("successful_").successful,
                           doc="``(M, T, n)`` resampled successful demos.")
    failed_ = property(lambda self: self._fitted_attr("failed_").failed, doc="``(N, T, n)`` resampled failed demos.")
    t_ = property(lambda self: self._fitted_attr("t_").t, doc="``(T,)`` phases.")
    n_dims_ = property(lambda self: int(self._fitted_attr("n_dims_").successful.shape[-1]),
                       doc="Spatial dimension ``n``.")
    mode_labels_ = property(lambda self: self._fitted_attr("mode_labels_").mode_labels,
                            doc="``(M,)`` long: discovered mode of every successful demo (0 the largest; all 0 "
                                "with the modes off, ``modes='none'`` or strict; None if loaded from an older state).")
    hazard_ = property(lambda self: self._fitted_attr("hazard_").hazard, doc="``(H, n)`` hazard points, or None.")
    encodings_ = property(lambda self: list(self._fitted_attr("encodings_").encodings.modes),
                          doc="Cartesian :class:`Encoding` of every successful mode (mode 0: the whole set).")
    failed_encoding_ = property(lambda self: self._fitted_attr("failed_encoding_").encodings.failed_cartesian,
                                doc="Cartesian :class:`Encoding` of the failed set, or None.")
    coord_encodings_ = property(lambda self: {c: list(v) for c, v in
                                              self._fitted_attr("coord_encodings_").encodings.successful.items()},
                                doc="Per encoded coordinate, the encodings of the successful modes.")
    coord_failed_ = property(lambda self: dict(self._fitted_attr("coord_failed_").encodings.failed),
                             doc="Per encoded coordinate, the failed set's encoding (or None).")

    @property
    def encoded_coordinates(self) -> tuple[str, ...]:
        """Coordinate systems the model encodes: Cartesian always, then the other cost terms."""
        return self._config.encoded_coordinates

    @property
    def modes_(self) -> list[tuple[int, ...]]:
        """Successful-demo indices of every mode (mode 0 is the whole set)."""
        return [e.members for e in self.fitted().encodings.modes]

    def problem(self, config: TLFSDConfig | None = None) -> Problem:
        """The fitted state, the settings (``config``: those of one call, else the model's) and the
        memo as one :class:`~tlfsd_torch.tlfsd.problem.Problem` (what every step of
        :mod:`tlfsd_torch.tlfsd` takes; rebuilt on each call, so never stale)."""
        return Problem(self.fitted(), self._config if config is None else config, self._memo)

    crossings_ = property(lambda self: self.fitted().crossings if self._keys else None,
                          doc="``(P, n + 1)`` crossing balls (centre, radius beyond the clearance floor; data units) "
                              "that refinement learned (:meth:`set_crossings`), or None.")

    def set_crossings(self, crossings: object) -> FittedModule:
        """Keep clear of balls at every time (the clearance, ``failure="clearance"``); returns ``self``.

        :meth:`refine` learns them where a failed reproduction met a failed demonstration
        (:func:`tlfsd_torch.refine.crossing_balls`). Each ball is kept at its radius plus the
        clearance floor (``clearance_floor`` of the chord), except where it holds the first or last
        constraint. A fit forgets them; saving keeps them.

        Parameters
        ----------
        crossings : array-like ``(P, n + 1)`` or None
            Centres (data units) then the radius beyond the floor (``>= 0``); ``None`` or empty: none.
        """
        state = self.fitted()
        c = None if crossings is None else torch.as_tensor(crossings, dtype=self.dtype, device=self.device)
        self._store(state.with_crossings(c).to_tensors())
        return self

    def _store(self, tensors: dict[str, Tensor]) -> None:
        """Replace the fitted-state buffers (own copies: no storage shared between them)."""
        for k in self._keys:
            delattr(self, buffer_name(k))
        for k, v in tensors.items():
            self.register_buffer(buffer_name(k), v.detach().clone())
        self._keys = tuple(tensors)
        self._forget()

    def _forget(self) -> None:
        self._view = None
        self._memo.clear()

    def _apply(self, fn, recurse=True):
        out = super()._apply(fn, recurse)
        probe = fn(torch.empty(0, dtype=self._dtype, device=self._device))  # what the conversion does
        self._dtype, self._device = probe.dtype, probe.device
        self._forget()
        return out

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        """Allocate the fitted-state buffers from the incoming shapes (only keys of a fitted state;
        others are left to the usual unexpected-key report), then load."""
        incoming = {state_key(k[len(prefix):]): v for k, v in state_dict.items()
                    if k.startswith(prefix) and "." not in k[len(prefix):]}
        if incoming:
            try:
                shapes = FittedState.from_tensors(incoming, self._config).to_tensors()
            except InputError as e:
                error_msgs.append(f"{type(self).__name__} at {prefix or 'top level'!r}: {e}")
                return
            self._store({k: torch.empty(v.shape, dtype=self._dtype if v.is_floating_point() else v.dtype,
                                        device=self._device) for k, v in shapes.items()})
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)
        self._forget()
