"""Model selection: the best candidate component count of every data set, by BIC or AIC."""

from __future__ import annotations

import math
from typing import Literal

import torch

from ..errors import InputError
from .params import GMMParams

__all__ = ["select_n_components"]


def select_n_components(
    params: GMMParams,
    criterion: Literal["bic", "aic"] = "bic",
    n_candidates: int | None = None,
) -> GMMParams:
    """Pick the best candidate ``K`` of every original data set.

    Parameters
    ----------
    params : GMMParams
        Output of :func:`~tlfsd_torch.mixture.fit.fit_gmm` with a sequence of candidates (batch
        ``B * n_candidates``, data set major).
    criterion : "bic" or "aic"
        Lower is better; ties go to the earlier candidate.
    n_candidates : int, optional
        Default ``params.n_candidates``.

    Returns
    -------
    GMMParams
        Batch ``B``, still padded to the largest candidate (see ``active``).
    """
    nc = params.n_candidates if n_candidates is None else int(n_candidates)
    if nc < 1 or params.batch_size % nc:
        raise InputError(f"batch {params.batch_size} is not a multiple of n_candidates={nc}")
    if criterion == "bic":
        score = params.bic()
    elif criterion == "aic":
        score = params.aic()
    else:
        raise InputError(f"criterion must be 'bic' or 'aic', got {criterion!r}")
    score = torch.nan_to_num(score, nan=math.inf).reshape(-1, nc)
    best = torch.argmin(score, dim=-1)
    idx = torch.arange(score.shape[0], device=best.device) * nc + best
    return params.select(idx)
