"""A neural LeRobot policy (ACT) trained on raw successful episodes vs on TLFSD-generated data.

Scene: ``data/reaching_2d_obstacle`` (10 successful, 6 failed mouse-like episodes round a hidden
box) and the env of that scene (``--env.type=tlfsd_point_reach_2d --env.scene=...``, horizon 50).

1. **raw**: the 10 successful episodes, resampled by arc length to the env's 51 states (the env
   moves at most 0.25 x the chord per step; the raw 30 fps episodes are 60-150 frames long);
2. **tlfsd**: TLFSD fitted on all 16 labelled episodes plans from ``--starts`` new starts drawn by
   the env (seeds 100000 + i, none of the evaluation seeds); the executed paths of the episodes the
   env labels successful become the dataset (``evaluate_policy``'s paths);
3. both written with :func:`tlfsd_torch.datasets.export_dataset`, with
   ``observation.environment_state = (goal, phase)`` per frame (what ACT needs besides the state;
   the env plugin adds the same key);
4. ``lerobot-train --policy.type=act`` (small: ``dim_model`` 64, 2 encoder layers, 1 decoder layer,
   chunk 10) for the same ``--steps`` on each, then ``lerobot-eval`` of each checkpoint and of TLFSD
   itself (``fit --policy-out``) on ``--episodes`` episodes with fixed seeds (0 ...).

Measured (one CPU thread, 5000 steps, 100 episodes): ACT on raw 98%, ACT on TLFSD data
100%, TLFSD 100% (wall 265 s); with ``--start-radius 0.12`` (starts wider than the demos') 99%, 100%,
100% (257 s). Each training takes about 100 s.

Prints a table and writes ``OUT/train_on_tlfsd_data.json``. Everything runs on the CPU, headless.
``lerobot-train`` needs ``accelerate``: ``pip install -e ".[train]"`` (not part of ``make``'s install).

    OMP_NUM_THREADS=2 .venv/bin/python examples/train_on_tlfsd_data.py [--steps 2000] [--episodes 100]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATASET = ROOT / "data" / "reaching_2d_obstacle"
ENV_ID = "tlfsd_torch/PointReach2D-v0"
HORIZON = 50


def _run(cmd: list[str], log: Path) -> float:
    """Run ``cmd`` (output to ``log``), raise on failure; returns its wall time (s)."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "2")}
    t0 = time.perf_counter()
    with log.open("w") as fh:
        r = subprocess.run(cmd, cwd=ROOT, env=env, stdout=fh, stderr=subprocess.STDOUT)
    if r.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed ({r.returncode}); see {log}")
    return time.perf_counter() - t0


def _env_state(goal: np.ndarray, T: int) -> np.ndarray:
    """``(T, n + 1)``: the goal and the phase ``t / HORIZON`` of every frame."""
    phase = np.minimum(np.arange(T) / HORIZON, 1.0)[:, None]
    return np.hstack([np.repeat(goal[None], T, 0), phase])


def build_datasets(out: Path, n_starts: int, start_radius: float | None) -> dict:
    """The raw and the TLFSD-generated datasets (module docstring); returns what they hold."""
    from tlfsd_torch import TLFSD
    from tlfsd_torch.datasets import export_dataset, load_labelled_episodes
    from tlfsd_torch.envs import scene_kwargs
    from tlfsd_torch.policies import evaluate_policy

    scene = scene_kwargs(str(DATASET))
    if start_radius is not None:
        scene["start_radius"] = start_radius
    goal = np.asarray(scene["goal"], dtype=np.float64)
    eps = load_labelled_episodes(DATASET)
    model = TLFSD(n_points=HORIZON + 1).fit(eps.successful, eps.failed)
    raw = [X.cpu().numpy() for X in model.successful_]  # arc-length resampled to the env's 51 states
    t0 = time.perf_counter()
    res = evaluate_policy(model, ENV_ID, n_starts, seed=100_000, env_kwargs=scene)
    gen = [p for p, ok in zip(res.paths, res.successes, strict=True) if ok]
    t_gen = time.perf_counter() - t0
    info = {"raw_episodes": len(raw), "tlfsd_starts": n_starts, "tlfsd_episodes": len(gen),
            "tlfsd_generation_s": t_gen}
    for name, episodes in (("raw", raw), ("tlfsd", gen)):
        export_dataset(out / f"ds_{name}", f"tlfsd_torch/reach2d_{name}", episodes, True, fps=25,
                       joints=[_env_state(goal, len(X)) for X in episodes],
                       joints_feature="observation.environment_state", joint_names=["goal_x", "goal_y", "phase"],
                       overwrite=True)
    return info


ACT = ["--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.dim_model=64",
       "--policy.dim_feedforward=256", "--policy.n_heads=4", "--policy.n_encoder_layers=2",
       "--policy.n_decoder_layers=1", "--policy.chunk_size=10", "--policy.n_action_steps=10",
       "--policy.use_vae=false"]


def train(out: Path, name: str, steps: int, batch: int) -> tuple[Path, float]:
    """``lerobot-train`` ACT on ``ds_{name}``; returns the last checkpoint's pretrained_model and the wall time."""
    run = out / f"train_{name}"
    cmd = [str(Path(sys.executable).parent / "lerobot-train"), f"--dataset.repo_id=tlfsd_torch/reach2d_{name}",
           f"--dataset.root={out / f'ds_{name}'}", *ACT, f"--steps={steps}", f"--batch_size={batch}",
           "--num_workers=0", f"--save_freq={steps}", "--log_freq=200", "--trackio.enable=false",
           f"--output_dir={run}", "--seed=0"]
    secs = _run(cmd, out / f"train_{name}.log")
    return run / "checkpoints" / "last" / "pretrained_model", secs


def evaluate(out: Path, name: str, policy: Path, episodes: int, start_radius: float | None) -> tuple[float, float]:
    """``lerobot-eval`` in the dataset's scene; returns ``(pc_success, wall s)``."""
    ev = out / f"eval_{name}"
    cmd = [str(Path(sys.executable).parent / "lerobot-eval"), f"--policy.path={policy}", "--policy.device=cpu",
           "--env.type=tlfsd_point_reach_2d", f"--env.scene={DATASET}", f"--eval.n_episodes={episodes}",
           f"--eval.batch_size={episodes}", "--eval.use_async_envs=false", "--eval.recording=true", "--seed=0",
           f"--output_dir={ev}"] + ([] if start_radius is None else [f"--env.start_radius={start_radius}"])
    if ev.exists():
        import shutil

        shutil.rmtree(ev)
    secs = _run(cmd, out / f"eval_{name}.log")
    return float(json.loads((ev / "eval_info.json").read_text())["overall"]["pc_success"]), secs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=2000, help="gradient steps per policy (default 2000)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--episodes", type=int, default=100, help="evaluation episodes (default 100)")
    p.add_argument("--starts", type=int, default=200, help="TLFSD starts for the generated dataset (default 200)")
    p.add_argument("--start-radius", type=float, default=None,
                   help="radius of the start ball, for the generated starts and the evaluation (default: the "
                        "scene's, the spread of its novel starts, 0.045 m)")
    p.add_argument("--out", default=str(ROOT / "out" / "train_on_tlfsd_data"))
    args = p.parse_args(argv)
    import importlib.util

    if importlib.util.find_spec("accelerate") is None:
        print("lerobot-train needs accelerate: pip install -e '.[train]'", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    info = build_datasets(out, args.starts, args.start_radius)
    rows = {}
    for name in ("raw", "tlfsd"):
        ckpt, t_train = train(out, name, args.steps, args.batch_size)
        pc, t_eval = evaluate(out, name, ckpt, args.episodes, args.start_radius)
        rows[f"ACT on {name}"] = {"pc_success": pc, "train_s": t_train, "eval_s": t_eval}
    pol = out / "tlfsd_policy"
    t_fit = _run([sys.executable, "-m", "tlfsd_torch", "fit", "--dataset", str(DATASET), "--n-points",
                  str(HORIZON + 1), "--policy-out", str(pol), "--no-progress"], out / "fit.log")
    pc, t_eval = evaluate(out, "tlfsd_itself", pol, args.episodes, args.start_radius)
    rows["TLFSD itself"] = {"pc_success": pc, "train_s": t_fit, "eval_s": t_eval}
    result = {**info, "start_radius": args.start_radius, "steps": args.steps, "batch_size": args.batch_size,
              "episodes": args.episodes,
              "methods": rows, "wall_s": time.perf_counter() - t_all}
    print(f"{'method':<16}{'success %':>10}{'train/fit s':>13}{'eval s':>8}")
    for k, r in rows.items():
        print(f"{k:<16}{r['pc_success']:>10.1f}{r['train_s']:>13.0f}{r['eval_s']:>8.0f}")
    print(f"raw: {info['raw_episodes']} episodes; tlfsd: {info['tlfsd_episodes']} of {args.starts} starts; "
          f"{args.steps} steps, batch {args.batch_size}; wall {result['wall_s']:.0f} s")
    (out / "train_on_tlfsd_data.json").write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
