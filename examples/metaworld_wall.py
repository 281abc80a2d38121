"""Hand paths of TLFSD and of the successful-only model round MetaWorld's wall (needs the metaworld extra).

Fits both models on the same labelled demos (5 + 5, :func:`tlfsd_torch.envs.metaworld.demonstrations`,
library defaults with ``resample="time"``), follows each with the P-controller on evaluation seeds
``0 .. n-1``, and draws the executed hand paths with the wall: for reach-wall-v3 in 3-D and from the
side (y-z), for push-wall-v3 in 3-D and from above (x-y, where the push goes round the wall's end).
The third row is push-wall-v3 with demos from a crowd (``demonstrator="crowd"``, demo seed 2000:
people take the puck round either end of the wall), where successful-only averages the two ends
into the wall and TLFSD plans from one end's demos. A path drawn dashed failed (no success, or it
touched the wall).

    python examples/metaworld_wall.py --out out --n 12

writes ``out/metaworld_wall.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.envs import metaworld as mw  # noqa: E402


def _box_faces(lo, hi):
    x, y, z = zip(lo, hi, strict=True)
    c = np.array([[x[i], y[j], z[k]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    idx = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    return [c[list(f)] for f in idx]


def run_task(name: str, n: int, demonstrator: str = "expert", seed: int = 1000) -> dict:
    task = mw.MetaWorldTask(name)
    demos = mw.demonstrations(task, 5, 5, seed=seed, demonstrator=demonstrator)
    models = {"TLFSD": TLFSD(resample="time").fit(demos.successful, demos.failed),
              "successful only": TLFSD(resample="time").fit(demos.successful)}
    runs = {k: [task.run(mw.PlanFollower(m, demos), s) for s in range(n)] for k, m in models.items()}
    return {"demos": demos, "runs": runs}


def draw(res: dict, title: str, ax3, ax2, dims: tuple[int, int]) -> None:
    lo, hi = mw.WALL_BOX
    ax3.add_collection3d(Poly3DCollection(_box_faces(lo, hi), alpha=0.35, facecolor="grey", edgecolor="k"))
    ax2.add_patch(plt.Rectangle((lo[dims[0]], lo[dims[1]]), hi[dims[0]] - lo[dims[0]], hi[dims[1]] - lo[dims[1]],
                                color="grey", alpha=0.5, label="wall"))
    d = res["demos"]
    for x, ok in zip(d.trajectories, d.labels, strict=True):
        kw = dict(color="green" if ok else "red", lw=0.8, alpha=0.45)
        ax3.plot(*x.T, **kw)
        ax2.plot(x[:, dims[0]], x[:, dims[1]], **kw)
    colors = {"TLFSD": "tab:blue", "successful only": "tab:orange"}
    for label, eps in res["runs"].items():
        rate = np.mean([e.label for e in eps])
        for i, e in enumerate(eps):
            kw = dict(color=colors[label], lw=1.4, ls="-" if e.label else "--",
                      label=f"{label} ({100 * rate:.0f}% of {len(eps)})" if i == 0 else None)
            ax3.plot(*e.hand.T, **kw)
            ax2.plot(e.hand[:, dims[0]], e.hand[:, dims[1]], **kw)
    ax2.plot([], [], color="green", lw=0.8, label="successful demos")
    ax2.plot([], [], color="red", lw=0.8, label="failed demos")
    names = "xyz"
    ax3.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title=f"{title}: hand paths")
    ax3.view_init(elev=22, azim=-60)
    ax2.set(xlabel=f"{names[dims[0]]} (m)", ylabel=f"{names[dims[1]]} (m)",
            title=f"{title}: {'side view' if dims == (1, 2) else 'view from above'}")
    if dims == (1, 2):
        ax2.text(0.02, 0.02, "paths are MetaWorld's hand (end-effector) point;\nthe fingers reach about 5 cm lower",
                 transform=ax2.transAxes, fontsize=7, va="bottom")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.legend(fontsize=7, loc="best")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out")
    ap.add_argument("--n", type=int, default=12, help="evaluation seeds per model (default 12)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = (("reach-wall-v3", (1, 2), "expert", 1000, "reach-wall-v3"),
            ("push-wall-v3", (0, 1), "expert", 1000, "push-wall-v3"),
            ("push-wall-v3", (0, 1), "crowd", 2000, "push-wall-v3, a crowd's demos"))
    fig = plt.figure(figsize=(13, 16.5))
    for row, (name, dims, demonstrator, seed, title) in enumerate(rows):
        res = run_task(name, args.n, demonstrator, seed)
        ax3 = fig.add_subplot(len(rows), 2, 2 * row + 1, projection="3d")
        ax2 = fig.add_subplot(len(rows), 2, 2 * row + 2)
        draw(res, title, ax3, ax2, dims)
        for k, eps in res["runs"].items():
            print(f"{title}: {k}: {sum(e.label for e in eps)}/{len(eps)} successful, "
                  f"{sum(e.wall_contact for e in eps)} touched the wall")
    fig.tight_layout()
    fig.savefig(out / "metaworld_wall.png", dpi=110, bbox_inches="tight")
    print(f"wrote {out / 'metaworld_wall.png'}")


if __name__ == "__main__":
    main()
