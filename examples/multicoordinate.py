"""Paper Fig. 6 / Sec. V: TLFSD in Cartesian, tangent and Laplacian coordinates.

Three failed and three successful mouse demonstrations (../shared/data/multicoordinate_2d), with a
start, a via-point and an end taken from a failed demo. Compares the Cartesian-only reproduction,
the multi-coordinate one with the paper's hand-set weights ``alpha = (0.001, 0.009, 0.99)``, and
the multi-coordinate one with ``alpha`` and ``smoothness`` tuned by gradient descent
(:func:`tlfsd_torch.tuning.tune`). Prints a table (CRV and mean tangent distance to the successful
demos: lower keeps their shape better; mean time-aligned distance to the failed demos: higher
avoids them more) and writes ``out/multicoordinate.png``.

    OMP_NUM_THREADS=1 .venv/bin/python examples/multicoordinate.py [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from tlfsd_torch import TLFSD
from tlfsd_torch.model import PAPER_ALPHA
from tlfsd_torch.paper.data import find_data_dir, load_paper_data
from tlfsd_torch.quadratic.objective import stencil_apply, tangent_stencil
from tlfsd_torch.tuning import crv_to_set, failed_distance, tune

ALL = ("cartesian", "tangent", "laplacian")


def scores(X: torch.Tensor, S: torch.Tensor, F: torch.Tensor) -> dict[str, float]:
    """CRV and tangent distance to the successful demos, distance to the failed ones (data units)."""
    G = tangent_stencil(X.shape[0], last="backward")
    tan = float((stencil_apply(G, X[None]) - stencil_apply(G, S)).norm(dim=-1).mean())
    return {"CRV to successful": crv_to_set(X, S), "tangent distance to successful": tan,
            "distance to failed": float(failed_distance(X, F))}


def run(verbose: bool = True) -> dict:
    """Fit the three variants; returns ``{"data", "rows": {name: (X, info, scores)}, "tuning"}``."""
    d = load_paper_data("multicoordinate_2d")
    S, F = torch.tensor(d.successful), torch.tensor(d.failed)
    rows = {}
    cart = TLFSD(resample="time").fit(S, F)
    X, info = cart.reproduce(d.constraints, return_info=True)
    rows["Cartesian only"] = (X, info, scores(X, S, F))
    multi = TLFSD(resample="time", coordinates=ALL, alpha=PAPER_ALPHA).fit(S, F)
    X, info = multi.reproduce(d.constraints, return_info=True)
    rows["multi-coordinate, paper alpha"] = (X, info, scores(X, S, F))
    res = tune(multi, d.constraints, params=("alpha", "smoothness"), steps=40, lr=0.2, progress=verbose)
    res.apply(multi)
    X, info = multi.reproduce(d.constraints, return_info=True)
    rows["multi-coordinate, tuned"] = (X, info, scores(X, S, F))
    if verbose:
        cols = list(next(iter(rows.values()))[2])
        print(f"{'reproduction':<32}" + "".join(f"{c:>32}" for c in cols) + f"{'constraint error':>18}")
        for name, (_, info, sc) in rows.items():
            print(f"{name:<32}" + "".join(f"{sc[c]:>32.3f}" for c in cols)
                  + f"{float(info['constraint_error']):>18.1e}")
        print(f"tuned alpha = ({', '.join(f'{a:.4g}' for a in res.alpha)}), smoothness = {res.smoothness:.4g} "
              f"(paper alpha = {PAPER_ALPHA}, smoothness = 0.01); tuning loss {res.initial_loss:.3f} -> "
              f"{res.loss:.3f}")
    return {"data": d, "rows": rows, "tuning": res}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "out"))
    args = ap.parse_args(argv)
    dd = find_data_dir()
    if dd is None or not (dd / "multicoordinate_2d.npz").is_file():
        print("skipped: paper data multicoordinate_2d not found (../shared/data or $TLFSD_DATA)")
        return 0
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = run()
    d = out["data"]
    fig, ax = plt.subplots(figsize=(7, 5.5))
    for i, X in enumerate(d.successful):
        ax.plot(X[:, 0], X[:, 1], color="tab:green", lw=1, alpha=0.6, label="successful demos" if i == 0 else None)
    for i, X in enumerate(d.failed):
        ax.plot(X[:, 0], X[:, 1], color="tab:red", lw=1, alpha=0.6, label="failed demos" if i == 0 else None)
    styles = {"Cartesian only": ("tab:blue", "--"), "multi-coordinate, paper alpha": ("black", "-"),
              "multi-coordinate, tuned": ("tab:purple", "-.")}
    for name, (X, _, sc) in out["rows"].items():
        c, ls = styles[name]
        ax.plot(X[:, 0], X[:, 1], color=c, ls=ls, lw=2.2, label=f"{name} (CRV {sc['CRV to successful']:.1f})")
    for k, v in d.constraints.items():
        ax.plot(*v, "ko", ms=7, zorder=5)
        ax.annotate({0: "start", 99: "end"}.get(k, f"via (t={k})"), v, textcoords="offset points", xytext=(6, 6))
    ax.set_aspect("equal")
    ax.set_title("Multi-coordinate TLFSD (paper Fig. 6)")
    ax.legend(fontsize=8, loc="best")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    path = Path(args.out) / "multicoordinate.png"
    fig.savefig(path, dpi=150, bbox_inches="tight")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
