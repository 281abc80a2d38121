"""Benchmark: a 500-episode LeRobot dataset through ``python -m tlfsd_torch fit``.

Writes, with :func:`tlfsd_torch.datasets.export_dataset`, a LeRobot v3.0 dataset of ``--episodes``
episodes (default 500: 3/4 successful, 1/4 failed) of exactly ``--frames`` frames (default 300) with
an ``--dims``-D ``observation.state`` (default 7), from
:func:`tlfsd_torch.tasks.scale_tasks.make_scale_task` (``--modes`` ways around the obstacle; each
demo, about ``--frames`` raw points long, is resampled linearly in its frame index to exactly
``--frames``); the label is ``next.success`` (true on the last frame of a successful episode, the
exporter's default, read back by the loader's ``any()`` rule). Then it times, as a subprocess, end
to end (Python start, imports, load, fit, save):

    python -m tlfsd_torch fit --dataset ROOT --out ROOT/../model.safetensors

with its progress bars on (they go to stderr and are kept in the JSON's ``stderr_tail``), and
reads the fitted model back to check that its reproductions from 100 random starts clear the
obstacle. The export (and the lerobot import before it) is timed separately. Goal: the fit command
under 30 s.

    .venv/bin/python benchmarks/bench_lerobot_scale.py [--episodes 500 --frames 300 --dims 7 --modes 2]
        [--threads 1] [--keep DIR] [--json benchmarks/results/lerobot_scale.json]

``--threads`` sets ``OMP_NUM_THREADS`` / ``MKL_NUM_THREADS`` of the fit command (default 1, as in
``bench_scale.py``; 0 leaves the environment as it is).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local dataset never needs the hub
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from bench_scale import code_state  # noqa: E402


def episodes(n_episodes: int, frames: int, n: int, modes: int, seed: int):
    """The task and its episodes, each resampled to exactly ``frames`` frames; labels (True = successful)."""
    from tlfsd_torch.tasks.scale_tasks import make_scale_task

    n_succ = (3 * n_episodes) // 4
    task = make_scale_task(n_succ, n, modes, n_failed=n_episodes - n_succ, points=frames, seed=seed)

    def exact(X: np.ndarray) -> np.ndarray:
        u, v = np.linspace(0.0, 1.0, X.shape[0]), np.linspace(0.0, 1.0, frames)
        return np.stack([np.interp(v, u, X[:, j]) for j in range(X.shape[1])], axis=1)

    eps = [exact(X) for X in task.successful + task.failed]
    return task, eps, [True] * n_succ + [False] * (n_episodes - n_succ)


def fit_command(root: Path, model: Path, threads: int, timeout: float) -> dict:
    """``python -m tlfsd_torch fit`` on ``root`` as a subprocess: wall time, status and the stderr timings."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if threads > 0:
        env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    cmd = [sys.executable, "-m", "tlfsd_torch", "fit", "--dataset", str(root), "--out", str(model)]
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return {"status": f"timeout after {timeout:g} s", "command": " ".join(cmd)}
    wall = time.perf_counter() - t0
    err = r.stderr.replace("\r", "\n")
    out = {"status": "ok" if r.returncode == 0 else f"exit {r.returncode}", "wall_s": wall,
           "command": " ".join(cmd), "stdout": r.stdout.strip(),
           "stderr_tail": [ln for ln in err.splitlines() if ln.strip()][-12:]}
    m = re.search(r"loaded .* in ([0-9.]+) s", err)
    out["load_s"] = float(m.group(1)) if m else None
    m = re.search(r"fitted in ([0-9.]+) s", err)
    out["fit_s"] = float(m.group(1)) if m else None
    out["progress_bars"] = bool(re.search(r"\d+%\|", err))
    return out


def check_model(model_path: Path, task) -> dict:
    """Reproductions of the saved model from 100 random starts: the fraction that clears the box."""
    import torch

    from tlfsd_torch.io import load_model

    model = load_model(model_path)
    starts = torch.as_tensor(task.sample_starts(100, seed=9), dtype=torch.float64)
    X = model.reproduce({0: starts, -1: torch.as_tensor(task.goal, dtype=torch.float64)}).numpy()
    return {"clear": float(np.mean([not task.hits_box(x) for x in X])), "n_modes": len(model.modes_)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--dims", type=int, default=7)
    ap.add_argument("--modes", type=int, default=2)
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--threads", type=int, default=1, help="OMP/MKL threads of the fit command (0: as inherited)")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds for the fit command")
    ap.add_argument("--keep", default=None, help="write the dataset and model under this folder (kept)")
    ap.add_argument("--json", default=str(HERE / "results" / "lerobot_scale.json"))
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(args.keep) if args.keep else Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        root, model = base / "scale_dataset", base / "model.safetensors"
        task, eps, labels = episodes(args.episodes, args.frames, args.dims, args.modes, args.seed)
        t0 = time.perf_counter()
        from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: F401  (tlfsd_torch imports it lazily)

        from tlfsd_torch.datasets import export_dataset

        t_import = time.perf_counter() - t0
        t0 = time.perf_counter()
        export_dataset(root, "bench/lerobot_scale", eps, labels, fps=30, overwrite=True)
        t_export = time.perf_counter() - t0
        print(f"{len(eps)} episodes x {args.frames} frames, n={args.dims}, {sum(labels)} successful; lerobot import "
              f"{t_import:.1f} s, export_dataset {t_export:.1f} s", flush=True)
        fit = fit_command(root, model, args.threads, args.timeout)
        fit.update(check_model(model, task) if fit["status"] == "ok" else {})
    verdict = "pass" if fit["status"] == "ok" and fit["wall_s"] < 30.0 else "FAIL"
    if fit["status"] == "ok":
        print(f"python -m tlfsd_torch fit: {fit['wall_s']:.1f} s end to end (load {fit['load_s']} s, fit "
              f"{fit['fit_s']} s, rest: start, imports, save), goal < 30 s: {verdict}; progress bars on stderr: "
              f"{fit['progress_bars']}; {fit['n_modes']} modes, {100 * fit['clear']:.0f}% of 100 starts clear the box")
    else:
        print(f"python -m tlfsd_torch fit: {fit['status']}: {fit.get('stderr_tail', [''])[-1:]}")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    import torch

    setup = {"episodes": args.episodes, "frames": args.frames, "dims": args.dims, "modes": args.modes,
             "seed": args.seed, "threads": args.threads, "torch": torch.__version__,
             "python": platform.python_version(), "cpus": os.cpu_count(), **code_state()}
    out.write_text(json.dumps({"setup": setup, "lerobot_import_s": t_import, "export_s": t_export, "fit_command": fit,
                               "goal_fit_command_lt_30s": verdict}, indent=2))
    print(f"wrote {out}")
    return 0 if fit["status"] == "ok" else 1


if __name__ == "__main__":
    sys.exit(main())
