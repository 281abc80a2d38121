"""A progress bar over the long steps of a fit (``TLFSD.fit(..., progress=True)``).

:class:`FitProgress` shows one ``tqdm.auto`` bar (a notebook widget in Jupyter, text elsewhere)
whose units are the steps of :data:`FIT_STEPS`, naming the step under way and its size. Disabled,
it imports nothing and each step costs a function call.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["FitProgress", "FIT_STEPS"]

FIT_STEPS = ("resample", "modes", "encode", "hazard")


class FitProgress:
    """Context manager: a bar of :data:`FIT_STEPS` (``enabled=True``) or nothing.

    Parameters
    ----------
    enabled : bool
    **tqdm_kwargs
        Passed to ``tqdm`` (``file``, ``disable``, ``leave``, ...).
    """

    def __init__(self, enabled: bool = False, **tqdm_kwargs: Any):
        self._bar = None
        if enabled:
            from tqdm.auto import tqdm

            kw = {"desc": "TLFSD fit", "unit": "step",
                  "bar_format": "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]", **tqdm_kwargs}
            self._bar = tqdm(total=len(FIT_STEPS), **kw)

    @contextmanager
    def step(self, name: str, detail: str = "") -> Iterator[None]:
        """Name ``name`` (one of :data:`FIT_STEPS`, with ``detail``) on the bar while the block runs."""
        if self._bar is None:
            yield
            return
        self._bar.set_postfix_str(f"{name} {detail}".strip(), refresh=True)
        yield
        self._bar.update(1)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.set_postfix_str("done", refresh=False)
            self._bar.close()
            self._bar = None

    def __enter__(self) -> FitProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
