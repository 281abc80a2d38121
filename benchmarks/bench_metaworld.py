"""TLFSD on benchmarks nobody here wrote: MetaWorld's wall tasks and Gymnasium-Robotics' PointMaze_UMaze.

Needs the ``metaworld`` extra (``pip install -e '.[metaworld]'``; ``make`` installs it).

For each task: labelled demonstrations (MetaWorld: the scripted expert for the successful set, the
straight controller and a careless expert for the failed one, :func:`tlfsd_torch.envs.metaworld.
demonstrations`; PointMaze: a person going round the U and the straight controller,
:func:`tlfsd_torch.envs.pointmaze.maze_demonstrations`), then success over ``--episodes`` episodes
with the fixed layout seeds ``0 .. N-1`` (the demos use seeds from ``--demo-seed`` up) for:

``tlfsd``            TLFSD on the successful and failed demos, followed with the P(D)-controller
``successful_only``  the same on the successful demos only
``gmr_mean``         the successful set's plain GMR mean, not conditioned on the layout
``straight``         the straight controller (P-controller at the goal, through the wall)
``bc_mlp``           behaviour cloning: a 2x256 torch MLP (:class:`tlfsd_torch.baselines.bc.MLPPolicy`)
                     on (observation, action) pairs of the successful demos
``expert``           (MetaWorld) the scripted expert itself, for reference

Success is what labels the demos: MetaWorld's success within 500 steps and no wall contact;
PointMaze's success within 300 steps. Every model uses the library's defaults; MetaWorld fits with
``resample="time"`` because the plan is played back in time against the gripper profile.
``--smoothness S`` fits both TLFSD models with that smoothness instead (a comparison, not the default).

Prints a table (success, env success without the contact rule, wall contacts, demos, wall time)
and writes ``--json PATH`` as ``{task: {method: success_rate}}`` (``--details PATH``: everything).

Example::

    python benchmarks/bench_metaworld.py --episodes 100 --json benchmarks/results/metaworld.json
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))

import torch  # noqa: E402

from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.baselines.bc import MLPPolicy  # noqa: E402
from tlfsd_torch.policies import GMRMeanPlanner  # noqa: E402

METAWORLD = ("reach-wall-v3", "push-wall-v3", "pick-place-wall-v3")
MAZE = "pointmaze-umaze"
DEFAULT_TASKS = ("reach-wall-v3", "push-wall-v3", "pick-place-wall-v3", MAZE)
METHODS = ("tlfsd", "successful_only", "gmr_mean", "straight", "bc_mlp", "expert")


def _bc(pairs: Any) -> Any:
    """A controller factory for the BC baseline; the MLP is trained on the first call only."""
    cache: dict[str, MLPPolicy] = {}

    def make(features: Any) -> Any:
        if "bc" not in cache:
            cache["bc"] = MLPPolicy(seed=0).fit(*pairs())
        bc = cache["bc"]
        return lambda obs, k: bc.predict(features(obs))

    return make


def setup_metaworld(name: str, n_s: int, n_f: int, demo_seed: int, demonstrator: str = "expert",
                    settings: dict | None = None) -> tuple[Any, Any, dict]:
    """The task, its demos, and a controller factory per method."""
    from tlfsd_torch.envs import metaworld as mw

    task = mw.MetaWorldTask(name)
    demos = mw.demonstrations(task, n_s, n_f, seed=demo_seed, demonstrator=demonstrator)
    settings = settings or {}
    full = TLFSD(resample="time", **settings).fit(demos.successful, demos.failed)
    so = TLFSD(resample="time", **settings).fit(demos.successful)
    bc = _bc(lambda: mw.behaviour_cloning_pairs(demos))
    return task, demos, {
        "tlfsd": lambda: mw.PlanFollower(full, demos),
        "successful_only": lambda: mw.PlanFollower(so, demos),
        "gmr_mean": lambda: mw.PlanFollower(GMRMeanPlanner(so), demos),
        "straight": lambda: mw.straight_controller(task),
        "bc_mlp": lambda: bc(mw.bc_features),
        "expert": lambda: mw.expert_controller(task),
    }


def setup_maze(n_s: int, n_f: int, demo_seed: int, settings: dict | None = None) -> tuple[Any, Any, dict]:
    from tlfsd_torch.envs import pointmaze as pm

    task = pm.PointMazeTask()
    demos = pm.maze_demonstrations(task, n_s, n_f, seed=demo_seed)
    settings = settings or {}
    full = TLFSD(**settings).fit(demos.successful, demos.failed)
    so = TLFSD(**settings).fit(demos.successful)

    def pairs() -> tuple[np.ndarray, np.ndarray]:   # (observation (6,), action (2,)) of the successful demos
        eps = [e for e in demos.episodes if e.label]
        X = np.concatenate([np.c_[e.xy[:-1], e.vel[:-1], np.tile(e.goal, (len(e.actions), 1))] for e in eps])
        return X, np.concatenate([e.actions for e in eps])

    bc = _bc(pairs)
    return task, demos, {
        "tlfsd": lambda: pm.MazePlanFollower(full, demos),
        "successful_only": lambda: pm.MazePlanFollower(so, demos),
        "gmr_mean": lambda: pm.MazePlanFollower(GMRMeanPlanner(so), demos),
        "straight": lambda: pm.straight_controller(),
        "bc_mlp": lambda: bc(lambda obs: obs),
    }


def _export(name: str, demos: Any, root: Path) -> None:
    """The task's demos as a LeRobot dataset at the env's own rate (MetaWorld 80 Hz, PointMaze 100 Hz)."""
    from tlfsd_torch.envs.demonstrators import export_demonstrations
    from tlfsd_torch.envs.metaworld import export_metaworld_demos

    if name == MAZE:
        export_demonstrations(demos, root, f"tlfsd_torch/{name}", fps=100, overwrite=True,
                              tasks=[f"{name}: {k}" for k in demos.kinds], names=["x", "y"])
    else:
        export_metaworld_demos(demos, root, f"tlfsd_torch/{name}", overwrite=True)


def evaluate(task: Any, make: Any, episodes: int) -> dict:
    """Run ``make()`` (a fresh controller) on seeds ``0 .. episodes-1``; rates and wall time."""
    t0 = time.perf_counter()
    eps = [task.run(make(), seed) for seed in range(episodes)]
    return {"success": float(np.mean([e.label for e in eps])), "env_success": float(np.mean([e.success for e in eps])),
            "wall_contact": float(np.mean([e.wall_contact for e in eps])), "eval_s": time.perf_counter() - t0,
            "failed_seeds": [e.seed for e in eps if not e.label]}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--tasks", default=",".join(DEFAULT_TASKS), help=f"comma list of {METAWORLD + (MAZE,)}")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--successful", type=int, default=5, help="successful demos per task")
    ap.add_argument("--failed", type=int, default=5, help="failed demos per task")
    ap.add_argument("--demo-seed", type=int, default=1000)
    ap.add_argument("--demonstrator", choices=("expert", "careful", "crowd"), default="expert",
                    help="MetaWorld's demos: the scripted expert, a careful person (the expert's route "
                         "with a 0-6 cm margin), or a crowd (over the wall or round either end, 0-10 cm "
                         "margins); see metaworld.demonstrations")
    ap.add_argument("--smoothness", type=float, default=None,
                    help="TLFSD's smoothness for both TLFSD models (default: the library's)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--details", type=Path, default=None)
    ap.add_argument("--export", type=Path, default=None,
                    help="also write each task's demos as a LeRobot dataset under this folder")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--mem-gb", type=float, default=8.0,
                    help="address-space cap: a run over it fails, not the machine")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cap = int(args.mem_gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    methods = [m for m in args.methods.split(",") if m]
    settings = {} if args.smoothness is None else {"smoothness": args.smoothness}
    out: dict[str, dict[str, float]] = {}
    details: dict[str, dict] = {}
    for name in [t for t in args.tasks.split(",") if t]:
        t0 = time.perf_counter()
        if name == MAZE:
            task, demos, makers = setup_maze(args.successful, args.failed, args.demo_seed, settings)
        elif name in METAWORLD:
            task, demos, makers = setup_metaworld(name, args.successful, args.failed, args.demo_seed,
                                                  args.demonstrator, settings)
        else:
            raise SystemExit(f"unknown task {name!r}")
        setup_s = time.perf_counter() - t0
        if args.export is not None:
            _export(name, demos, args.export / name)
        n_s = sum(demos.labels)
        details[name] = {"demos": {"successful": n_s, "failed": len(demos) - n_s, "kinds": list(demos.kinds)},
                         "setup_s": setup_s, "settings": settings, "methods": {}}
        out[name] = {}
        for m in methods:
            if m not in makers:
                continue
            r = evaluate(task, makers[m], args.episodes)
            out[name][m] = r["success"]
            details[name]["methods"][m] = r
            print(f"{name:20s} {m:16s} success {100 * r['success']:5.1f}%  env {100 * r['env_success']:5.1f}%  "
                  f"contact {100 * r['wall_contact']:5.1f}%  {r['eval_s']:6.1f} s", file=sys.stderr)
    _table(out, details, args.episodes)
    for path, obj in ((args.json, out), (args.details, details)):
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(obj, indent=2))
    return details


def _table(out: dict, details: dict, episodes: int) -> None:
    methods = [m for m in METHODS if any(m in v for v in out.values())]
    print(f"\nsuccess over {episodes} episodes (seeds 0..{episodes - 1}); env success without the contact rule "
          "in brackets where it differs\n")
    print("| task | demos (succ. + failed) | " + " | ".join(methods) + " | wall time |")
    print("|---" * (len(methods) + 3) + "|")
    for task, rates in out.items():
        d = details[task]
        cells = []
        for m in methods:
            if m not in rates:
                cells.append("")
                continue
            r = d["methods"][m]
            c = f"{100 * r['success']:.0f}%"
            if abs(r["env_success"] - r["success"]) > 1e-9:
                c += f" ({100 * r['env_success']:.0f}%)"
            cells.append(c)
        wall = d["setup_s"] + sum(r["eval_s"] for r in d["methods"].values())
        dm = d["demos"]
        print(f"| {task} | {dm['successful']} + {dm['failed']} | " + " | ".join(cells) + f" | {wall:.0f} s |")


if __name__ == "__main__":
    main()
