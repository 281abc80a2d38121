"""TLFSD as a Gymnasium policy: fit from scripted labelled demos, evaluate 100 random starts.

For each registered obstacle env (point 2-D, point 3-D, UR5e), the scripted demonstrator gives
6 demonstrations around the hidden box (on different sides) and 3 through it, labelled by the
env's own success test. Three policies follow a plan from every observed start (all starts in one
batched call) and are scored by ``info["is_success"]`` over the same seeds 0..N-1:

- TLFSD fitted on the successful and the failed demos;
- the same model fitted on the successful demos only;
- following the plain GMR mean of the successful demos.

Writes out/gym_policy.png (rollouts, Cartesian; UR5e: the tool path).

    OMP_NUM_THREADS=1 .venv/bin/python examples/gym_policy.py [--episodes 100] [--seed 0] [--envs ...]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import tlfsd_torch.envs as te  # noqa: E402
from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.envs.demonstrators import scripted_demonstrations  # noqa: E402
from tlfsd_torch.policies import GMRMeanPlanner, evaluate_policy  # noqa: E402

METHODS = ("TLFSD", "successful only", "GMR mean")


def fit_models(env_id: str, demo_seed: int = 0):
    """``(tlfsd, successful_only, demos, env)`` for an env id."""
    env = gym.make(env_id)
    demos = scripted_demonstrations(env, n_around=6, n_through=3, seed=demo_seed)
    T = env.unwrapped.horizon + 1
    model = TLFSD(n_points=T).fit(demos.successful, demos.failed)
    model_ok = TLFSD(n_points=T).fit(demos.successful)
    return model, model_ok, demos, env


def compare(env_id: str, n_episodes: int = 100, seed: int = 0):
    """Success of the three policies over seeds ``seed .. seed + n_episodes - 1``."""
    model, model_ok, demos, env = fit_models(env_id)
    planners = {"TLFSD": model, "successful only": model_ok, "GMR mean": GMRMeanPlanner(model_ok)}
    results = {}
    for name, planner in planners.items():
        t0 = time.perf_counter()
        results[name] = evaluate_policy(planner, env_id, n_episodes, seed=seed)
        results[name].wall_s = time.perf_counter() - t0
    return results, demos, env


def _draw(ax, env, demos, result, title, views):
    u = env.unwrapped
    i, j = views
    C = u.obstacle.corners()
    lo, hi = C.min(0), C.max(0)
    ax.add_patch(plt.Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], color="0.5", alpha=0.7, zorder=1))
    for xc, ok in zip(demos.cartesian, demos.labels, strict=True):
        ax.plot(xc[:, i], xc[:, j], "--", lw=0.8, color="tab:green" if ok else "tab:red", alpha=0.6, zorder=2)
    for p, ok in list(zip(result.paths, result.successes, strict=True))[:30]:
        P = u.to_cartesian(p)
        ax.plot(P[:, i], P[:, j], "-", lw=0.9, color="tab:blue" if ok else "tab:orange", alpha=0.8, zorder=3)
    g = u.to_cartesian(u.goal)
    ax.plot(g[i], g[j], "k*", ms=10, zorder=4)
    ax.set_title(f"{title}: {100 * result.success_rate:.0f}%", fontsize=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("xyz"[i])
    ax.set_ylabel("xyz"[j])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--envs", nargs="*", default=list(te.ENV_IDS))
    ap.add_argument("--out", default="out/gym_policy.png")
    args = ap.parse_args()
    te.register_envs()
    rows = []
    fig, axes = plt.subplots(len(args.envs), 3, figsize=(11, 3.3 * len(args.envs)), squeeze=False)
    print(f"success over {args.episodes} random starts (seeds {args.seed}..{args.seed + args.episodes - 1})")
    print(f"{'env':32s} " + " ".join(f"{m:>16s}" for m in METHODS))
    for r, env_id in enumerate(args.envs):
        results, demos, env = compare(env_id, args.episodes, args.seed)
        rows.append((env_id, results))
        print(f"{env_id:32s} " + " ".join(f"{100 * results[m].success_rate:15.0f}%" for m in METHODS)
              + f"   (demos: {len(demos.successful)} successful, {len(demos.failed)} failed; "
              f"TLFSD eval {results['TLFSD'].wall_s:.1f} s, {results['TLFSD'].n_reproduce_calls} plan call)")
        views = (0, 1) if "UR5e" not in env_id else (1, 0)
        for c, m in enumerate(METHODS):
            _draw(axes[r, c], env, demos, results[m], f"{env_id.split('/')[1]} - {m}", views)
    fig.suptitle("rollouts (blue: success, orange: failure; dashed: demos, green ok / red failed)", fontsize=10)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
