"""Failed-only refinement (paper Sec. IV-E, Fig. 5): from one failed demo to a reproduction that clears.

The model sees one failed demonstration and nothing else; ``model.refine(constraints, label,
max_iterations=3)`` reproduces between the demo's start and end, asks the labeller (here: "no
point or segment inside the hidden box grown by a margin"), and after a failure tries again.
With the library defaults (the clearance) a failed-only reproduction keeps a clearance of
``clearance_floor`` times the chord (first 0.1) from the failed mean and from every failed demo,
inside a bound (every point within half the chord of the start-goal segment: bounded by
construction), and bends smoothly (a small bending term); each failure doubles the floor (no
refit). ``failure="weight"`` (the paper's failed term at the budgeted weight: each failure joins the
failed set and the model is refitted) is run the same way.

Rows: a generated layout (:func:`tlfsd_torch.tasks.rescue.make_failed_only_layout`, 2-D, its own
units and rotation) and, when the paper data is present (``../shared/data`` or ``$TLFSD_DATA``),
the paper's ``iterate_from_failure_2d`` (skipped with a message otherwise). Columns: defaults,
``failure="weight"``. Each panel: the failed demo (red), the hidden box (grey; the label's grown box
dashed grey), each iteration's reproduction (red shades: labelled failed, green: labelled
successful, numbered), the bound region (the capsule of radius half the chord around the
start-goal segment, dashed blue) and the constraints (black dots); the legend gives each
reproduction's path length (relative to the chord) and its number of turns sharper than 90 degrees.
Writes ``OUT/failed_only.png`` and prints, per case and method, the iterations to success.

The refined model's crossing balls (where a failed reproduction met the failed demo,
``model.crossings_``) are drawn as dashed purple circles at the radius kept.

Measured (this script): on the generated layout the defaults clear at iteration 1
(length 1.37 chords), ``failure="weight"`` not within 3; on the paper data (``TLFSD()`` at its
default 100 points, the data's constraints by phase) the defaults clear at iteration 2 (1.95
chords, no turn sharper than 90 degrees: the first reproduction crosses the failed demo inside
the box, the second keeps clear of that crossing), ``failure="weight"`` not within 3. About 3 s
on one CPU thread.

    OMP_NUM_THREADS=1 .venv/bin/python examples/failed_only.py [--out OUT] [--seed SEED] [--data DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from tlfsd_torch import TLFSD
from tlfsd_torch.geometry import Box
from tlfsd_torch.paper.data import find_data_dir, load_paper_data
from tlfsd_torch.plotting import draw_box_2d, draw_crossings_2d
from tlfsd_torch.tasks.rescue import make_failed_only_layout

LAYOUT_SEED = 1725727888  # a 2-D layout of make_failed_only_suite(16, seed=0, dims=(2,)) that needs 3 iterations
MAX_ITERATIONS = 3
METHODS = {"defaults (clearance)": {}, 'failure="weight"': {"failure": "weight"}}


def _np(x) -> np.ndarray:
    return np.asarray(x.detach().cpu().numpy() if hasattr(x, "detach") else x, dtype=np.float64)


def _box(meta: dict, grow: bool) -> Box:
    o = meta["obstacle"]
    m = o["success_margin"] if grow else 0.0
    return Box(center=[o["x_min"] + o["width"] / 2, o["y_min"] + o["height"] / 2],
               half_extents=[o["width"] / 2 + m, o["height"] / 2 + m], rotation=np.eye(2))


def generated_case(seed: int) -> dict:
    lay = make_failed_only_layout(np.random.default_rng(seed), 2, seed=seed)
    return {"name": f"generated layout (seed {seed}, |start-goal| = {lay.chord_length:.3g})",
            "failed": lay.failed, "constraints": lay.constraints, "obstacle": lay.obstacle,
            "label_box": lay.label_box, "label": lay.label, "n_points": None}


def paper_case(data_dir: str | None) -> dict | None:
    d_dir = Path(data_dir) if data_dir else find_data_dir()
    if d_dir is None or not (d_dir / "iterate_from_failure_2d.npz").is_file():
        return None
    d = load_paper_data("iterate_from_failure_2d", d_dir)
    grown = _box(d.meta, grow=True)

    def label(X) -> bool:  # as examples/iterate_from_failure.py: no point inside the grown rectangle
        return not bool(grown.contains(_np(X)).any())

    cons = d.constraints_at(TLFSD().n_points)  # the data's indices (its own 75 points) at the default's phases
    return {"name": "paper data iterate_from_failure_2d", "failed": list(d.failed), "constraints": cons,
            "obstacle": _box(d.meta, grow=False), "label_box": grown, "label": label, "n_points": None}


def run_case(case: dict, kw: dict) -> tuple:
    """``(history, seconds)`` of ``TLFSD(**kw).refine(...)`` on ``case``."""
    model = TLFSD(**({"n_points": case["n_points"]} if case["n_points"] else {}), **kw)
    t0 = time.perf_counter()
    hist = model.refine(case["constraints"], case["label"], max_iterations=MAX_ITERATIONS, failed=case["failed"])
    return hist, time.perf_counter() - t0


def _capsule(ax, a: np.ndarray, b: np.ndarray, r: float) -> None:
    """The outline of the points within ``r`` of the segment ``[a, b]`` (dashed)."""
    u = (b - a) / np.linalg.norm(b - a)
    v = np.array([-u[1], u[0]])
    th = np.linspace(-np.pi / 2, np.pi / 2, 60)
    cap_b = b + r * (np.cos(th)[:, None] * u + np.sin(th)[:, None] * v)
    cap_a = a + r * (-np.cos(th)[:, None] * u - np.sin(th)[:, None] * v)
    P = np.vstack([cap_b, cap_a, cap_b[:1]])
    ax.plot(P[:, 0], P[:, 1], ls="--", color="#1f4e9c", lw=1.1, alpha=0.8, label="bound: half the chord", zorder=1)


def draw_case(ax, case: dict, hist, method: str, secs: float) -> None:
    cons = {k: _np(v) for k, v in case["constraints"].items()}
    a, b = _ends(cons)
    chord = float(np.linalg.norm(b - a))
    draw_box_2d(ax, case["obstacle"], label="hidden box")
    draw_box_2d(ax, case["label_box"], label="label: clear of this box", facecolor="none", edgecolor="0.35",
                hatch=None, ls="--", alpha=1.0, lw=1.0)
    _capsule(ax, a, b, 0.5 * chord)
    for i, D in enumerate(case["failed"]):
        D = _np(D)
        ax.plot(D[:, 0], D[:, 1], color="#d62728", lw=2.6, label="failed demo" if i == 0 else None, zorder=3)
    reps = hist.reproductions
    n_fail = sum(not s.label for s in reps)
    k_fail = 0
    for s in reps:
        X = _np(s.trajectory)
        if s.label:
            color, lw = "#1a9e1a", 2.6
        else:
            k_fail += 1
            shade = k_fail / max(n_fail, 1)
            color, lw = (1.0 - 0.45 * shade, 0.55 - 0.45 * shade, 0.1 + 0.1 * shade), 1.8
        L, turns = _shape(X, chord)
        ax.plot(X[:, 0], X[:, 1], color=color, lw=lw, zorder=4,
                label=f"iteration {s.iteration}: {'success' if s.label else 'failed'}\n"
                      f"   {L:.2f} x chord long, {turns} turn(s) > 90°")
        j = int(0.5 * (X.shape[0] - 1))  # number the curve at its middle
        ax.annotate(str(s.iteration), X[j], xytext=(4, 4), textcoords="offset points", fontsize=10,
                    color=color, fontweight="bold", zorder=6)
    P = np.stack(list(cons.values()))
    ax.plot(P[:, 0], P[:, 1], "ko", ms=6, zorder=7, label="constraints")
    draw_crossings_2d(ax, hist.model, cons)
    # equal aspect, the capsule in view
    lo = np.minimum(a, b) - 0.5 * chord
    hi = np.maximum(a, b) + 0.5 * chord
    pts = np.vstack([lo, hi] + [_np(s.trajectory) for s in reps] + [_np(D) for D in case["failed"]])
    lo, hi = pts.min(0), pts.max(0)
    mid, half = 0.5 * (lo + hi), 0.53 * float(np.max(hi - lo))
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_aspect("equal")
    ax.grid(alpha=0.25)
    ax.tick_params(labelsize=8)
    ax.ticklabel_format(style="sci", scilimits=(-2, 3))
    verdict = (f"clear at iteration {hist.n_iterations}" if hist.succeeded
               else f"not clear after {hist.n_iterations} iterations")
    ax.set_title(f"{case['name']}\n{method}: {verdict} ({secs:.1f} s)", fontsize=10)
    ax.legend(fontsize=8.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--out", default="out", help="output folder (default out/)")
    p.add_argument("--seed", type=int, default=LAYOUT_SEED,
                   help=f"seed of the generated layout (default {LAYOUT_SEED})")
    p.add_argument("--data", default=None, help="folder of the paper data (default ../shared/data or $TLFSD_DATA)")
    a = p.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = time.perf_counter()
    cases = [generated_case(a.seed)]
    paper = paper_case(a.data)
    if paper is None:
        print("skipped the paper row: iterate_from_failure_2d not found (../shared/data, $TLFSD_DATA or --data)")
    else:
        cases.append(paper)
    fig, grid = plt.subplots(len(cases), 2, figsize=(15.0, 5.8 * len(cases)), squeeze=False)
    print(f"refine(..., max_iterations={MAX_ITERATIONS}) from one failed demo:")
    print(f"{'case':<60}{'method':<22}{'iterations to success':>22}{'bounded':>9}{'last: length/chord':>20}"
          f"{'turns>90':>9}{'time':>8}")
    for row, case in zip(grid, cases, strict=True):
        for ax, (method, kw) in zip(row, METHODS.items(), strict=True):
            hist, secs = run_case(case, kw)
            draw_case(ax, case, hist, method, secs)
            a_, b_ = _ends({k: _np(v) for k, v in case["constraints"].items()})
            its = str(hist.n_iterations) if hist.succeeded else f"none in {hist.n_iterations}"
            bounded = all(_bounded(_np(s.trajectory), a_, b_) for s in hist.reproductions)
            L, turns = _shape(_np(hist.reproductions[-1].trajectory), float(np.linalg.norm(b_ - a_)))
            print(f"{case['name']:<60}{method:<22}{its:>22}{'yes' if bounded else 'no':>9}{L:>20.2f}{turns:>9}"
                  f"{secs:>7.1f}s")
    fig.tight_layout()
    fig.subplots_adjust(wspace=0.62, hspace=0.32)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "failed_only.png", dpi=130, bbox_inches="tight")
    print(f"wrote {out / 'failed_only.png'} ({time.perf_counter() - t0:.1f} s)")
    return 0


def _shape(X: np.ndarray, chord: float) -> tuple[float, int]:
    """Path length of ``X`` relative to ``chord`` and the number of turns sharper than 90 degrees."""
    d = np.diff(X, axis=0)
    n = np.linalg.norm(d, axis=1)
    cos = (d[1:] * d[:-1]).sum(1) / np.maximum(n[1:] * n[:-1], 1e-300)
    return float(n.sum() / chord), int((cos < 0).sum())


def _ends(cons: dict) -> tuple[np.ndarray, np.ndarray]:
    """The first and the last constrained point (index ``-1`` counts as the last)."""
    keys = sorted(cons, key=lambda k: k if k >= 0 else 10**9)
    return cons[keys[0]], cons[keys[-1]]


def _bounded(X: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """No point of ``X`` farther from the segment ``[a, b]`` than half its length."""
    ab = b - a
    s = np.clip((X - a) @ ab / float(ab @ ab), 0.0, 1.0)
    return bool(np.linalg.norm(X - (a + s[:, None] * ab), axis=1).max() <= 0.5 * np.linalg.norm(ab) * (1 + 1e-9))


if __name__ == "__main__":
    sys.exit(main())
