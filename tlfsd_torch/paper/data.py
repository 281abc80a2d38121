"""Loader for the paper's demonstration sets (``../shared/data``), kept outside the project.

The folder is found from ``$TLFSD_DATA``, else ``<repo>/../shared/data``, else
``./../shared/data``. Nothing is downloaded; where the folder is absent,
:func:`find_data_dir` returns ``None`` and callers skip or fall back to generated data.
"""

from __future__ import annotations

import json
import operator
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConstraintError, InputError, TooFewPointsError

__all__ = ["PaperData", "find_data_dir", "load_paper_data", "PAPER_SETS"]

PAPER_SETS = (
    "reaching_obstacle_2d",
    "curves_2d",
    "pushing_2d",
    "writing_2d",
    "iterate_from_failure_2d",
    "multicoordinate_2d",
    "reaching_3d",
    "pushing_3d",
)


@dataclass
class PaperData:
    """One experiment of the paper.

    Attributes
    ----------
    name : str
    successful, failed : ndarray
        ``(M, T, n)`` and ``(N, T, n)`` preprocessed demos (M or N may be 0).
    raw_successful, raw_failed : list of ndarray
        The demos before resampling, each ``(T_i, n)``.
    constraints : dict {int: ndarray (n,)}
        The experiment's constraints at its ``constraint_index`` (empty if none). The indices are
        in the data's own sampling, ``0 .. n_points - 1`` with :attr:`n_points` the demos' number
        of samples (e.g. ``{0, 74}`` for the 75 samples of ``iterate_from_failure_2d``), not in a
        model's: passed to a model with another ``n_points`` (``TLFSD()`` has 100) they pin the
        points at the wrong phase, e.g. the goal at 74 % of the motion. Use
        :meth:`constraints_at` ``(model_n_points)`` for a model's resolution.
    meta : dict
        The experiment's JSON (paper figure, obstacle or scene, reference settings, claim).
    """

    name: str
    successful: np.ndarray
    failed: np.ndarray
    raw_successful: list[np.ndarray]
    raw_failed: list[np.ndarray]
    constraints: dict[int, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_points(self) -> int:
        """The demos' number of samples ``T``, the sampling that :attr:`constraints` indexes."""
        arr = self.successful if self.successful.shape[0] else self.failed
        return int(arr.shape[1])

    def constraints_at(self, n_points: int) -> dict[int, np.ndarray]:
        """The constraints re-indexed for a trajectory of ``n_points`` samples, by phase.

        Index ``i`` of the data's :attr:`n_points` samples goes to
        ``round(i * (n_points - 1) / (self.n_points - 1))`` (Python's ``round``, half to even):
        the first sample maps to ``0`` and the last to ``n_points - 1`` exactly, and an interior
        via-point keeps its fraction of the motion. Pass the result to a model built with the
        same ``n_points``, e.g. ``TLFSD().refine(d.constraints_at(100), ...)``.

        Parameters
        ----------
        n_points : int
            The model's number of samples ``T'`` (at least 2).

        Returns
        -------
        dict {int: ndarray (n,)}
            The constraint points (float64 copies, each ``(n,)``) keyed by index in
            ``0 .. n_points - 1``; ``constraints_at(self.n_points)`` equals :attr:`constraints`.
            Empty where the experiment has no constraints.

        Raises
        ------
        InputError
            ``n_points`` is not an integer.
        TooFewPointsError
            ``n_points`` < 2 (an :class:`InputError`).
        ConstraintError
            Two constraints fall on the same index at this resolution (``n_points`` too small to
            tell them apart), or a stored index is outside the data's sampling (an
            :class:`InputError`).
        """
        if isinstance(n_points, bool | np.bool_):
            raise InputError(f"n_points must be an integer >= 2, got {n_points!r}")
        try:
            n_new = operator.index(n_points)
        except TypeError:
            raise InputError(f"n_points must be an integer >= 2, got {n_points!r}") from None
        if n_new < 2:
            raise TooFewPointsError(f"n_points must be an integer >= 2, got {n_new}")
        n_old = self.n_points
        out: dict[int, np.ndarray] = {}
        src: dict[int, int] = {}
        for i, v in self.constraints.items():
            if not -n_old <= i < n_old:
                raise ConstraintError(f"constraint index {i} is outside the data's {n_old} samples")
            i = i % n_old
            j = 0 if i == 0 else (n_new - 1 if i == n_old - 1 else round(i * (n_new - 1) / (n_old - 1)))
            if j in out:
                raise ConstraintError(
                    f"constraints {src[j]} and {i} of the data's {n_old} samples both fall on index {j} of "
                    f"{n_new}; use more points")
            out[j], src[j] = np.array(v, dtype=np.float64), i
        return out


def find_data_dir() -> Path | None:
    """The paper-data folder, or ``None`` where it is absent."""
    cands = []
    if os.environ.get("TLFSD_DATA"):
        cands.append(Path(os.environ["TLFSD_DATA"]))
    repo = Path(__file__).resolve().parents[1]
    cands += [repo.parent / "shared" / "data", Path.cwd().parent / "shared" / "data"]
    for c in cands:
        if (c / "reaching_obstacle_2d.npz").is_file():
            return c
    return None


def load_paper_data(name: str, data_dir: str | Path | None = None) -> PaperData:
    """Load experiment ``name`` (one of :data:`PAPER_SETS`)."""
    if name not in PAPER_SETS:
        raise InputError(f"unknown experiment {name!r}; choose one of {', '.join(PAPER_SETS)}")
    d = Path(data_dir) if data_dir is not None else find_data_dir()
    if d is None or not (d / f"{name}.npz").is_file():
        raise FileNotFoundError(
            f"paper data {name!r} not found (looked in $TLFSD_DATA and ../shared/data); set TLFSD_DATA to the folder"
        )
    z = np.load(d / f"{name}.npz", allow_pickle=False)
    meta = json.loads((d / f"{name}.json").read_text())
    raw_s = sorted((k for k in z.files if k.startswith("raw_successful_")), key=lambda k: int(k.rsplit("_", 1)[1]))
    raw_f = sorted((k for k in z.files if k.startswith("raw_failed_")), key=lambda k: int(k.rsplit("_", 1)[1]))
    idx = meta.get("constraint_index", [])
    vals = z["constraint_value"] if "constraint_value" in z.files else np.zeros((0, z["successful"].shape[-1]))
    cons = {int(i): np.asarray(v, dtype=np.float64) for i, v in zip(idx, vals, strict=False)}
    return PaperData(
        name=name,
        successful=np.asarray(z["successful"], dtype=np.float64),
        failed=np.asarray(z["failed"], dtype=np.float64),
        raw_successful=[np.asarray(z[k]) for k in raw_s],
        raw_failed=[np.asarray(z[k]) for k in raw_f],
        constraints=cons,
        meta=meta,
    )
