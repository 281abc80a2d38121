"""Loading labelled episodes from a LeRobot dataset: bulk column read vs frame-by-frame ``ds[i]``.

    .venv/bin/python benchmarks/bench_datasets.py [--episodes 200] [--frames 200] [--repeats 3]

Writes a 200-episode x 200-frame dataset (3-D positions, next.success) once to a cache folder
with ``tlfsd_torch.datasets.export_dataset``, then times, in the same process:

- ``load_labelled_episodes`` (open + one bulk ``select_columns(...).with_format("torch")`` read,
  sliced per episode), best of ``--repeats``; also the read alone on an already open dataset;
- the naive loop ``[ds[i] for i in range(len(ds))]`` grouped by episode (one run).

Prints a table and writes ``benchmarks/results/datasets.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tlfsd_torch.datasets import export_dataset, load_labelled_episodes, open_dataset  # noqa: E402


def make(root: Path, n_ep: int, n_fr: int) -> float:
    rng = np.random.default_rng(0)
    eps = [np.cumsum(rng.normal(0.0, 0.01, (n_fr, 3)), axis=0) for _ in range(n_ep)]
    t = time.perf_counter()
    export_dataset(root, "bench/datasets", eps, [i % 3 != 0 for i in range(n_ep)], fps=30, overwrite=True)
    return time.perf_counter() - t


def frame_by_frame(root: Path) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    ds = open_dataset(root)
    by_ep: dict[int, list] = {}
    for i in range(len(ds)):
        f = ds[i]
        by_ep.setdefault(int(f["episode_index"]), []).append((f["observation.state"], bool(f["next.success"])))
    succ, fail = [], []
    for _, frames in sorted(by_ep.items()):
        X = torch.stack([x for x, _ in frames]).double()
        (succ if any(s for _, s in frames) else fail).append(X)
    return succ, fail


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cache", default="/tmp/tlfsd_bench_datasets")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "datasets.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    root = Path(args.cache) / f"ep{args.episodes}_fr{args.frames}"
    write_s = None
    if not (root / "meta" / "info.json").is_file():
        write_s = make(root, args.episodes, args.frames)
    open_dataset(root)  # warm imports (lerobot, datasets, pyarrow) out of the timings

    bulk = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        L = load_labelled_episodes(root)
        bulk.append(time.perf_counter() - t)
    ds = open_dataset(root)
    read = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        ds.hf_dataset.select_columns(["observation.state", "next.success", "timestamp", "index"]).with_format(
            "torch")[:]
        read.append(time.perf_counter() - t)
    t = time.perf_counter()
    succ, fail = frame_by_frame(root)
    naive = time.perf_counter() - t
    same = len(succ) == len(L.successful) and all(torch.equal(a, b) for a, b in zip(succ, L.successful, strict=True))

    import lerobot

    res = {
        "episodes": args.episodes, "frames_per_episode": args.frames, "n": 3,
        "load_labelled_episodes_s": min(bulk), "load_labelled_episodes_all_s": bulk,
        "bulk_read_only_s": min(read), "frame_by_frame_s": naive, "speedup": naive / min(bulk),
        "same_result": bool(same), "dataset_write_s": write_s,
        "lerobot": getattr(lerobot, "__version__", "?"), "torch": torch.__version__,
        "python": platform.python_version(), "machine": f"{platform.machine()}, {os.cpu_count()} cpus",
    }
    rows = [("load_labelled_episodes (open + bulk read + split)", res["load_labelled_episodes_s"]),
            ("  bulk column read alone (dataset open)", res["bulk_read_only_s"]),
            ("frame by frame ds[i]", res["frame_by_frame_s"])]
    print(f"{args.episodes} episodes x {args.frames} frames, lerobot {res['lerobot']}")
    print(f"{'method':52s} {'seconds':>9s}")
    for name, v in rows:
        print(f"{name:52s} {v:9.3f}")
    print(f"speed-up {res['speedup']:.0f}x, same episodes: {same}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
