"""Paper Fig. 2(d) and Table I: TLFSD against DMP and LTE on the writing skill (``writing_2d``).

One successful and one failed mouse demonstration share their end point. Every method reproduces
between the **failed** demo's start and end (the data's constraints), and is scored against the
successful demo, point by point (both have 100 points indexed by time):

- SSE: :func:`tlfsd_torch.metrics.sse` with ``reduction="mean"``, i.e. ``sum_i |x_i - y_i|^2 / (N n)``
  (the paper's Table I convention: its LTE row 154.0 is this mean, not the plain sum);
- SEA: :func:`tlfsd_torch.metrics.swept_error_area` (area between the curves / N);
- CRV: :func:`tlfsd_torch.metrics.curvature_difference` (L1 difference of un-halved Laplacians).

Methods: TLFSD (successful + failed, library defaults but ``resample="time"`` so that point ``i``
of the reproduction is compared with point ``i`` of the demo, as the metrics require), DMP
(Pastor et al. 2009, from the successful demo, new start and goal), LTE (Nierhoff et al. 2016,
the successful demo with start and end pinned). A multi-coordinate TLFSD row (Cartesian + tangent
+ Laplacian, the paper's Sec. V) is added when the installed :class:`~tlfsd_torch.TLFSD` accepts
``coordinates=``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..baselines import DMP, LTE
from ..config import TLFSDConfig
from ..metrics import curvature_difference, sse, swept_error_area
from ..model import TLFSD
from ..plotting import plot_model_2d
from ..quadratic.coordinates import PAPER_ALPHA
from .common import Claim, ExperimentResult, mark_constraints, new_figure, resolve_data_dir, save_figure, to_np
from .data import load_paper_data

__all__ = ["run", "multi_coordinate_available", "MULTI_COORDINATE_ALPHA"]

#: The paper's multi-coordinate weights (alpha_C, alpha_G, alpha_L), from its Sec. V / Fig. 6 settings
#: (``multicoordinate_2d.json``); Table I gives none for the writing task.
MULTI_COORDINATE_ALPHA = PAPER_ALPHA


def multi_coordinate_available() -> bool:
    """Whether the installed TLFSD takes ``coordinates=`` (multi-coordinate encoding): a setting of its config."""
    return "coordinates" in TLFSDConfig.field_names()


def _metrics(X, Y) -> tuple[float, float, float]:
    return float(sse(X, Y, reduction="mean")), float(swept_error_area(X, Y)), float(curvature_difference(X, Y))


def _single_coordinate_rows(S, F, T: int, cons) -> tuple[dict[str, np.ndarray], dict[str, float], float, float]:
    """TLFSD (successful + failed), DMP and LTE (successful only): ``(X, constraint error, eta, eta*)``."""
    recs: dict[str, np.ndarray] = {}
    errs: dict[str, float] = {}
    m = TLFSD(n_points=T, resample="time").fit(successful=S, failed=F)
    X, info = m.reproduce(cons, return_info=True)
    recs["TLFSD"], errs["TLFSD"] = to_np(X), float(info["constraint_error"])
    # DMP and LTE know no failures: fitted on the successful demo, they get the same start and goal
    recs["DMP"] = to_np(DMP(T).fit(successful=S).reproduce(cons))
    recs["LTE"] = to_np(LTE(T, resample="time").fit(successful=S).reproduce(cons))
    for k in ("DMP", "LTE"):
        errs[k] = max(float(np.linalg.norm(recs[k][i] - to_np(v))) for i, v in cons.items())
    return recs, errs, float(info["eta"]), float(info["eta_critical"])


def _multi_coordinate_rows(S, F, T: int, cons, recs: dict, errs: dict) -> tuple[list[str], list[str]]:
    """Add the multi-coordinate TLFSD rows to ``recs`` / ``errs``; returns their names and notes."""
    if not multi_coordinate_available():
        return [], ["multi-coordinate: not available (the installed TLFSD takes no coordinates=)"]
    names: list[str] = []
    notes: list[str] = []
    for label, alpha in (("TLFSD multi-coord., paper alpha", MULTI_COORDINATE_ALPHA),
                         ("TLFSD multi-coord., equal alpha", (1.0, 1.0, 1.0))):
        try:
            mm = TLFSD(n_points=T, resample="time", coordinates=("cartesian", "tangent", "laplacian"),
                       alpha=alpha).fit(successful=S, failed=F)
            Xm, im = mm.reproduce(cons, return_info=True)
        except TypeError as e:  # the signature has the name but not (yet) the behaviour
            notes.append(f"multi-coordinate: not available ({e})")
            break
        names.append(label)
        recs[label], errs[label] = to_np(Xm), float(im["constraint_error"])
        notes.append(f"{label}: coordinates=(cartesian, tangent, laplacian), alpha={alpha}, "
                     f"eta = {float(im['eta']) / float(im['eta_critical']):.2f} eta*")
    return names, notes


def _claims(ours: dict[str, tuple[float, float, float]], mc_names: list[str]) -> list[Claim]:
    """The three Table I claims from the ``(SSE, SEA, CRV)`` of every method."""
    t, dm, lt = ours["TLFSD"], ours["DMP"], ours["LTE"]
    claims = [
        Claim("TLFSD has lower SSE and SEA than both DMP and LTE (paper: 29.2 / 2.1 vs 140.4 / 4.9 and 154.0 / 5.6)",
              t[0] < min(dm[0], lt[0]) and t[1] < min(dm[1], lt[1]),
              f"SSE {t[0]:.1f} vs DMP {dm[0]:.1f}, LTE {lt[0]:.1f}; "
              f"SEA {t[1]:.2f} vs DMP {dm[1]:.2f}, LTE {lt[1]:.2f}"),
        Claim("LTE has the lowest CRV of the three (paper: 1.0 vs DMP 9.1, TLFSD 15.5)",
              lt[2] < min(t[2], dm[2]),
              f"CRV LTE {lt[2]:.2f}, DMP {dm[2]:.2f}, TLFSD {t[2]:.1f}"),
    ]
    if not mc_names:
        return claims + [Claim("Multi-coordinate TLFSD brings CRV below the Cartesian TLFSD's", False,
                               "not measured: multi-coordinate TLFSD is not available in this installation")]
    return claims + [Claim(
        "Multi-coordinate TLFSD brings CRV below the Cartesian TLFSD's", all(ours[k][2] < t[2] for k in mc_names),
        "; ".join(f"{k}: CRV {ours[k][2]:.2f} (SSE {ours[k][0]:.1f}, SEA {ours[k][1]:.2f})" for k in mc_names)
        + f" vs Cartesian CRV {t[2]:.1f} (SSE {t[0]:.1f}, SEA {t[1]:.2f}): the curvature is kept at the price of "
        "SSE and SEA (the Laplacian term keeps the demo's shape translated to the new start, as LTE does)")]


def _figure(out_dir, S, F, cons, T: int, recs: dict, ours: dict, paper: dict) -> Path:
    """Fig. 2(d): the reproductions, and Table I (ours vs the paper's) beside them."""
    fig, (ax, axt) = new_figure(2, width=6.0, height=5.0)
    plot_model_2d(ax, successful=S, failed=F, show_gmr=False,
                  reproductions={k: recs[k] for k in recs},
                  title="Fig. 2(d): writing, reproductions from the failed demo's start")
    mark_constraints(ax, cons, T)
    ax.legend(fontsize=8, loc="best")
    axt.axis("off")
    cell = [[k, f"{a:.1f}", _fmt(paper.get(k, {}).get("SSE")), f"{b:.2f}", _fmt(paper.get(k, {}).get("SEA")),
             f"{c:.2f}", _fmt(paper.get(k, {}).get("CRV"))] for k, (a, b, c) in ours.items()]
    tab = axt.table(cellText=cell, colLabels=["method", "SSE", "paper", "SEA", "paper", "CRV", "paper"],
                    loc="center", cellLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(9)
    tab.auto_set_column_width(list(range(7)))
    tab.scale(1.0, 1.6)
    axt.set_title("Table I: dissimilarity to the successful demo\n(ours vs paper; SSE = mean squared error)",
                  fontsize=10)
    return save_figure(fig, out_dir, "writing_dmp_lte.png")


def run(out_dir: str | Path = "out", data_dir: str | Path | None = None, *, figure: bool = True) -> ExperimentResult:
    """Table I and Fig. 2(d). Returns the table, the claims and the figure path.

    ``values`` holds, per method name, ``(SSE, SEA, CRV)`` (SSE as the mean), the reproductions
    ``(100, 2)`` under ``"X"`` and ``"multi_coordinate"`` (the names of the multi-coordinate rows; empty
    where not available).
    """
    t0 = time.perf_counter()
    d = load_paper_data("writing_2d", resolve_data_dir(data_dir))
    S, F = d.successful, d.failed
    T = d.n_points
    cons = {(-1 if i == T - 1 else i): v for i, v in d.constraints.items()}
    paper = d.meta["paper_table_I"]

    recs, errs, eta, eta_c = _single_coordinate_rows(S, F, T, cons)
    mc_names, mc_notes = _multi_coordinate_rows(S, F, T, cons, recs, errs)
    ours = {k: _metrics(v, S[0]) for k, v in recs.items()}
    headers = ["method", "SSE (mean)", "paper", "SEA", "paper", "CRV", "paper", "constraint err"]
    rows = [[k, a, paper.get(k, {}).get("SSE"), b, paper.get(k, {}).get("SEA"), c, paper.get(k, {}).get("CRV"),
             errs[k]] for k, (a, b, c) in ours.items()]
    notes = [
        "SSE is the mean form sum_i |x_i - y_i|^2 / (N n), the paper's Table I convention; SEA = swept area / N; "
        "CRV = L1 difference of un-halved Laplacian coordinates; all against the successful demo.",
        f"TLFSD: library defaults, resample='time', eta = {eta:.3g} (eta* = {eta_c:.3g}, "
        f"{eta / eta_c:.2f} eta*) chosen by the divergence budget; the paper used lambda=3000, 6 components.",
        "DMP: 30 basis functions, K=156.25, critically damped; LTE: exact positional constraints. "
        "Both use the successful demo only (they cannot use failures).",
    ] + mc_notes
    fig_path = _figure(out_dir, S, F, cons, T, recs, ours, paper) if figure else None
    return ExperimentResult(
        name="writing_2d", title="Fig. 2(d) and Table I: TLFSD vs DMP and LTE (writing)",
        headers=headers, rows=rows, claims=_claims(ours, mc_names), notes=notes, figure=fig_path,
        values={"metrics": ours, "X": recs, "multi_coordinate": mc_names, "eta": eta, "eta_critical": eta_c,
                "constraint_error": errs},
        seconds=time.perf_counter() - t0,
    )


def _fmt(v) -> str:
    return "-" if v is None else f"{v:g}"
