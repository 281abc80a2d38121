"""Near misses: successful demos round a sharp bend close to a hidden box, failed ones clip it.

A *near-miss task* (:mod:`tlfsd_torch.tasks.near_miss`): every successful demo hops over a small
box with a gap of 1-3 % of the chord, each at its own pace; the failed demos take the same route
a little too close and clip the box. A plan pulled tauter than the demos cuts the bend and clips
it too. Three reproductions under ``{0: start, -1: goal}``:

* ``TLFSD, smoothness=0.01``: the fixed smoothness of earlier versions;
* ``successful only``: ``TLFSD().fit(successful)`` (defaults: ``smoothness="auto"``);
* ``TLFSD``: ``TLFSD().fit(successful, failed)`` (defaults).

The figure (``OUT/near_miss.png``) shows one 2-D task whole and zoomed on the bend; the table
gives the rates on ``--n`` generated tasks (2-D and 3-D alternating): clear of the box, inside
1.3x the demonstrated envelope, and both ("good").

    OMP_NUM_THREADS=1 .venv/bin/python examples/near_miss.py [--out OUT] [--n 20] [--seed 12345]

About 15 s with the defaults on one CPU thread; ``benchmarks/heldout.py --kinds near_miss`` gives
the 100-task numbers (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))

from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.tasks import make_suite, make_task, plot_task  # noqa: E402

METHODS = {
    "TLFSD, smoothness=0.01": lambda t: TLFSD(smoothness=0.01).fit(t.successful, t.failed),
    "successful only": lambda t: TLFSD().fit(t.successful),
    "TLFSD": lambda t: TLFSD().fit(t.successful, t.failed),
}


def reproductions(task) -> dict[str, np.ndarray]:
    """Every method's reproduction of ``task``, ``(T, n)`` arrays."""
    return {name: make(task).reproduce(task.constraints).numpy() for name, make in METHODS.items()}


def figure(task, out: Path) -> Path:
    """The task whole and zoomed on the bend, with every reproduction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    reps = reproductions(task)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    for ax in axes:
        plot_task(task, reps, ax=ax, legend=ax is axes[0])
    box = task.obstacle
    c, h = np.asarray(box.center), float(np.max(box.half_extents)) * 2.5
    axes[1].set_xlim(c[0] - h, c[0] + h)
    axes[1].set_ylim(c[1] - h, c[1] + h)
    axes[1].set_aspect("equal")
    verdict = ", ".join(f"{k}: {'clear' if task.is_clear(X) else 'clips'}" for k, X in reps.items())
    axes[1].set_title(f"at the bend ({verdict})", fontsize=8)
    fig.tight_layout()
    path = out / "near_miss.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out"))
    ap.add_argument("--n", type=int, default=20, help="tasks for the table (2-D and 3-D alternating)")
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--task-seed", type=int, default=5, help="the 2-D task of the figure")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    print("figure:", figure(make_task("near_miss", args.task_seed, n=2), args.out))
    rows = {name: [] for name in METHODS}
    for task in make_suite(args.n, args.seed, kinds=("near_miss",)):
        for name, X in reproductions(task).items():
            rows[name].append(task.evaluate(X))
    print(f"\n{'method':24s} {'clear':>7s} {'within':>7s} {'good':>7s}   ({args.n} near-miss tasks, seed {args.seed})")
    for name, evs in rows.items():
        rate = {k: 100 * np.mean([e[k] for e in evs]) for k in ("clear", "within", "good")}
        print(f"{name:24s} {rate['clear']:6.0f}% {rate['within']:6.0f}% {rate['good']:6.0f}%")


if __name__ == "__main__":
    main()
