"""Rescue tasks: the failed demos say "leave this side at once", and the default reproduction listens.

A *rescue task* (:func:`tlfsd_torch.tasks.rescue.make_rescue_task`): the new start lies among the
failed demos' starts, deep on the side where they run, and the hazard they ran into (a box the
model never sees) begins right after it; the successful demos start elsewhere and never come near.
A reproduction that follows the successful demos' shape with the default smoothness returns to them
too slowly and clips the box. Three models, all with library defaults otherwise, reproduce under
``{0: start, -1: goal}``:

* ``successful only``: ``TLFSD().fit(successful)`` (the failed demos unused);
* ``failure="weight"``: the paper's failed term at the budgeted weight;
* ``default (clearance)``: ``TLFSD().fit(successful, failed)``: the model's own reproduction is kept
  unless it comes closer to the failed GMR mean than the successful demos are; there it is replaced
  by the certified local minimiser of the same cost under that clearance.

The figure (``OUT/rescue.png``) has one panel per 2-D task (seeds picked from ``make_rescue_suite``
to show a typical rescue, millimetre-size units and a task where the weight also works), each with
the successful demos (green), the failed demos (red, dashed), the hidden box (grey), the clearance
zone around the failed GMR mean (light red: a point inside it is closer to the failed mean than
the successful demos are) with the points where the clearance is active (black dots, each joined
to its point of the failed mean), and the three reproductions; the last panel gives the rates on
``--n`` generated tasks (2-D and 3-D alternating): clear of the box, inside 1.3x the demonstrated
envelope, and both ("good"). The same table is printed.

    OMP_NUM_THREADS=1 .venv/bin/python examples/rescue.py [--out OUT] [--n 20] [--seed 0]

About 20 s with the defaults (``--n 20``) on one CPU thread. ``benchmarks/bench_rescue.py --n 100``
gives the 100-task numbers (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from tlfsd_torch import TLFSD
from tlfsd_torch.plotting import draw_box_2d
from tlfsd_torch.tasks.rescue import RescueTask, make_rescue_suite, make_rescue_task

# (seed, why it is shown): 2-D tasks of make_rescue_suite(20, seed=0)
PANEL_SEEDS = [(1611118368, "typical"), (1036092915, "small units"), (2033170336, "the weight also clears")]

METHODS = {  # name -> (TLFSD keyword arguments, use the failed demos)
    "successful only": ({}, False),
    'failure="weight"': ({"failure": "weight"}, True),
    "default (clearance)": ({}, True),
}
STYLE = {
    "successful only": dict(color="#3d7fe0", lw=2.4, ls="-", zorder=6),
    'failure="weight"': dict(color="#e08a00", lw=1.6, ls=(0, (4, 2)), zorder=7),
    "default (clearance)": dict(color="k", lw=4.2, ls="-", zorder=5),
}
SHORT = {"successful only": "succ.-only", 'failure="weight"': "weight", "default (clearance)": "default"}


def _np(x) -> np.ndarray:
    return np.asarray(x.detach().cpu().numpy() if hasattr(x, "detach") else x, dtype=np.float64)


def reproduce_all(task: RescueTask) -> dict[str, dict]:
    """Every method on ``task``: ``{name: {"X", "eval", "model", "info"}}``."""
    out = {}
    for name, (kw, use_failed) in METHODS.items():
        model = TLFSD(**kw).fit(task.successful, task.failed if use_failed else None)
        X, info = model.reproduce(task.constraints, return_info=True)
        X = _np(X)
        out[name] = {"X": X, "eval": task.evaluate(X), "model": model, "info": info}
    return out


def _clearance_zone(ax, m_f: np.ndarray, r: np.ndarray, lim: tuple) -> None:
    """Shade the union of the discs ``|p - m_f(t)| < r_t`` (rasterised on the axis limits)."""
    (x0, x1), (y0, y1) = lim
    xs, ys = np.linspace(x0, x1, 360), np.linspace(y0, y1, 360)
    P = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    keep = r > 0
    if not keep.any():
        return
    inside = np.zeros(P.shape[0], dtype=bool)
    for c, rad in zip(m_f[keep], r[keep], strict=True):
        inside |= ((P - c) ** 2).sum(-1) < rad * rad
    Z = inside.reshape(ys.size, xs.size).astype(float)
    ax.contourf(xs, ys, Z, levels=[0.5, 1.5], colors=["#d62728"], alpha=0.12, zorder=0)
    ax.contour(xs, ys, Z, levels=[0.5], colors=["#d62728"], linewidths=0.6, alpha=0.5, zorder=0)


def draw_task(ax, task: RescueTask, res: dict[str, dict], why: str) -> None:
    """One 2-D rescue panel (module docstring)."""
    pts = np.concatenate([*task.successful, *task.failed, task.obstacle.corners(),
                          *[r["X"] for r in res.values()]])
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.06 * float(np.max(hi - lo))
    mid, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + pad
    lim = ((mid[0] - half, mid[0] + half), (mid[1] - half, mid[1] + half))

    best = res["default (clearance)"]
    c = best["info"]["clearance"]
    m_f = _np(best["model"].gmr("failed")[0])
    r = _np(c["radius"])[0]
    _clearance_zone(ax, m_f, r, lim)
    draw_box_2d(ax, task.obstacle, label="hidden box")
    for i, D in enumerate(task.successful):
        ax.plot(D[:, 0], D[:, 1], color="#2ca02c", lw=1.1, alpha=0.9, label="successful demos" if i == 0 else None)
    for i, D in enumerate(task.failed):
        ax.plot(D[:, 0], D[:, 1], color="#d62728", lw=1.1, ls="--", alpha=0.9, label="failed demos" if i == 0 else None)
    ax.plot(m_f[:, 0], m_f[:, 1], color="#d62728", lw=0.8, ls=":", label="failed GMR mean")
    for name, rr in res.items():
        X = rr["X"]
        ax.plot(X[:, 0], X[:, 1], label=name, **STYLE[name])
    # where the clearance is active: the point, joined to the failed mean at the same t (length r_t)
    active = np.flatnonzero(_np(c["multipliers"])[0] > 0) if bool(c["solved"]) else np.array([], dtype=int)
    X = best["X"]
    for k, t in enumerate(active):
        ax.plot([m_f[t, 0], X[t, 0]], [m_f[t, 1], X[t, 1]], color="#8b0000", lw=1.0, zorder=7)
        ax.plot(X[t, 0], X[t, 1], "o", mfc="#ff4040", mec="k", mew=1.0, ms=6, zorder=8,
                label="clearance active (joined to failed mean)" if k == 0 else None)
    ax.plot(*task.start, "o", color="k", mfc="white", mew=1.8, ms=8, zorder=8, label="start")
    ax.plot(*task.goal, "*", color="k", ms=13, zorder=8, label="goal")
    ax.set_xlim(*lim[0])
    ax.set_ylim(*lim[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.25)
    ax.tick_params(labelsize=8)
    ax.ticklabel_format(style="sci", scilimits=(-2, 3))
    Q = task.info["rotation"]
    angle = math.degrees(math.atan2(Q[1, 0], Q[0, 0]))
    verdict = ", ".join(f"{SHORT[n]}: {'clear' if rr['eval']['clear'] else 'hits box'}" for n, rr in res.items())
    same = np.abs(res["successful only"]["X"] - res['failure="weight"']["X"]).max() <= 1e-6 * task.scale
    if same:  # the budgeted weight is 0 here: the weight reproduction is the successful-only one
        verdict += "\n(weight: eta = 0, drawn on top of succ.-only)"
    ax.set_title(f"{why}: |start-goal| = {task.scale:.3g}, rotated {angle:.0f}°\n{verdict}", fontsize=10)


def rates(tasks: list[RescueTask]) -> dict[str, dict[str, float]]:
    """Fractions clear / inside the envelope / good per method on ``tasks`` (and ``good_2d``, ``good_3d``)."""
    recs: dict[str, list[dict]] = {name: [] for name in METHODS}
    for task in tasks:
        for name, rr in reproduce_all(task).items():
            recs[name].append({**rr["eval"], "n": task.n})
    out = {}
    for name, ev in recs.items():
        out[name] = {k: float(np.mean([e[k] for e in ev])) for k in ("clear", "within", "good")}
        for n in (2, 3):
            sub = [e["good"] for e in ev if e["n"] == n]
            out[name][f"good_{n}d"] = float(np.mean(sub)) if sub else float("nan")
    return out


def draw_rates(ax, rt: dict[str, dict[str, float]], n: int) -> None:
    keys = [("clear", "clear of the box"), ("within", "inside 1.3x envelope"), ("good", "good (both)")]
    w = 0.26
    for i, name in enumerate(METHODS):
        vals = [100 * rt[name][k] for k, _ in keys]
        xs = np.arange(len(keys)) + (i - 1) * w
        bars = ax.bar(xs, vals, w, color=STYLE[name]["color"] if name != "default (clearance)" else "0.15",
                      label=name)
        for b, v in zip(bars, vals, strict=True):
            ax.text(b.get_x() + b.get_width() / 2, v + 1.5, f"{v:.0f}", ha="center", fontsize=8)
    ax.set_xticks(np.arange(len(keys)), [lab for _, lab in keys], fontsize=9)
    ax.set_ylim(0, 112)
    ax.set_ylabel("% of reproductions", fontsize=9)
    ax.set_title(f"{n} generated rescue tasks (2-D and 3-D), library defaults", fontsize=10)
    ax.legend(fontsize=9, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=3, frameon=False)
    ax.grid(axis="y", alpha=0.25)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--out", default="out", help="output folder (default out/)")
    p.add_argument("--n", type=int, default=20, help="generated tasks for the rates (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the generated suite (default 0)")
    a = p.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = time.perf_counter()
    fig, grid = plt.subplots(2, 2, figsize=(11.5, 10.5))
    axes = list(grid.flat)
    print("panels (2-D tasks):")
    for ax, (seed, why) in zip(axes, PANEL_SEEDS, strict=False):
        task = make_rescue_task(np.random.default_rng(seed), 2, seed=seed)
        res = reproduce_all(task)
        draw_task(ax, task, res, why)
        c = res["default (clearance)"]["info"]["clearance"]
        print(f"  seed {seed} ({why}), |start-goal| {task.scale:.3g}: "
              + ", ".join(f"{n} {'clear' if r['eval']['clear'] else 'hits box'}" for n, r in res.items())
              + f"; clearance solved {bool(c['solved'])}, certified {bool(c['certified'])}, "
              f"{int((c['multipliers'] > 0).sum())} active point(s)")
    from matplotlib.patches import Patch

    handles, labels = axes[0].get_legend_handles_labels()
    handles.append(Patch(facecolor="#d62728", alpha=0.15, edgecolor="#d62728", lw=0.6))
    labels.append("clearance zone: closer to the failed mean\nthan the successful demos (default keeps out)")
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=10, frameon=False, bbox_to_anchor=(0.5, 0.0))

    tasks = make_rescue_suite(a.n, seed=a.seed)
    rt = rates(tasks)
    draw_rates(axes[-1], rt, a.n)
    print(f"\n{a.n} generated rescue tasks (make_rescue_suite({a.n}, seed={a.seed}), 2-D and 3-D alternating):")
    print(f"{'method':<22}{'clear':>8}{'inside envelope':>17}{'good':>8}{'good 2-D':>10}{'good 3-D':>10}")
    for name, v in rt.items():
        print(f"{name:<22}{v['clear']:>8.0%}{v['within']:>17.0%}{v['good']:>8.0%}{v['good_2d']:>10.0%}"
              f"{v['good_3d']:>10.0%}")

    fig.tight_layout(rect=(0, 0.07, 1, 1))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "rescue.png", dpi=130, bbox_inches="tight")
    print(f"\nwrote {out / 'rescue.png'} ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
