"""TLFSD on benchmarks nobody here wrote: MetaWorld's wall tasks and Gymnasium-Robotics' PointMaze_UMaze.

Needs the ``metaworld`` extra (``pip install -e '.[metaworld]'``; ``make`` installs it).

For each task: labelled demonstrations (MetaWorld: the scripted expert for the successful set, the
straight controller and a careless expert for the failed one, :func:`tlfsd_torch.envs.metaworld.
demonstrations`; PointMaze: a person going round the U and the straight controller,
:func:`tlfsd_torch.envs.pointmaze.maze_demonstrations`), then success over ``--episodes`` episodes
with the fixed layout seeds ``0 .. N-1`` (the demos use seeds from ``--demo-seed`` up) for:

``tlfsd``            TLFSD on the successful and failed demos, followed with the P(D)-controller
``successful_only``  the same on the successful demos only
``nearest_demo``     a single demo: the successful demo nearest to the episode's constraints (start,
                     via points, goal), warped through them (:class:`tlfsd_torch.baselines.NearestDemo`),
                     followed the same way (MetaWorld: with that demo's own timing and gripper profile)
``gmr_mean``         the successful set's plain GMR mean, not conditioned on the layout
``straight``         the straight controller (P-controller at the goal, through the wall)
``bc_mlp``           behaviour cloning: a 2x256 torch MLP (:class:`tlfsd_torch.baselines.bc.MLPPolicy`)
                     on (observation, action) pairs of the successful demos
``expert``           (MetaWorld) the scripted expert itself, for reference

``pointmaze-random`` is PointMaze with a new start cell (the U's lower arm) and goal cell (its upper
arm) in every episode, and a crowd's demos on random cells (:mod:`tlfsd_torch.envs.pointmaze_random`):
a rate over starts and goals the demos never had, whatever ``--demonstrator`` says.

Success is what labels the demos: MetaWorld's success within 500 steps and no wall contact;
PointMaze's success within 300 steps (``pointmaze-random``: and no wall contact). Every model uses
the library's defaults; MetaWorld fits with ``resample="time"`` because the plan is played back in
time against the gripper profile.
``--smoothness S`` fits both TLFSD models with that smoothness instead (a comparison, not the default).

Prints a table (success, env success without the contact rule, wall contacts, demos, wall time)
and writes ``--json PATH`` as ``{task: {method: success_rate}}`` (``--details PATH``: everything).

``--demo-seeds 4000,5000,...`` runs every task at each demo seed (a fresh demo set, fresh fits, the
same evaluation seeds): a table per demo seed, then the mean and the minimum over the demo seeds
per task and method, and how the failures split (wall contact with env success, env failure
without contact, both); ``--json`` is then ``{task: {method: {"mean", "min", "per_seed": {seed:
rate}}}}`` and ``--details`` ``{task: {seed: ...}}``.

Example::

    python benchmarks/bench_metaworld.py --episodes 100 --json benchmarks/results/metaworld.json
    python benchmarks/bench_metaworld.py --tasks push-wall-v3,reach-wall-v3 --demonstrator crowd \
        --demo-seeds 4000,5000,6000,7000,8000 --methods tlfsd,successful_only,nearest_demo
    python benchmarks/bench_metaworld.py --tasks pointmaze-random --demo-seeds 4000,5000,6000 \
        --methods tlfsd,successful_only,nearest_demo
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
from tlfsd_torch.baselines import NearestDemo  # noqa: E402
from tlfsd_torch.baselines.bc import MLPPolicy  # noqa: E402
from tlfsd_torch.policies import GMRMeanPlanner  # noqa: E402

METAWORLD = ("reach-wall-v3", "push-wall-v3", "pick-place-wall-v3")
MAZE = "pointmaze-umaze"
MAZE_RANDOM = "pointmaze-random"
DEFAULT_TASKS = ("reach-wall-v3", "push-wall-v3", "pick-place-wall-v3", MAZE)
METHODS = ("tlfsd", "successful_only", "nearest_demo", "gmr_mean", "straight", "bc_mlp", "expert")


def _bc(pairs: Any) -> Any:
    """A controller factory for the BC baseline; the MLP is trained on the first call only."""
    cache: dict[str, MLPPolicy] = {}

    def make(features: Any) -> Any:
        if "bc" not in cache:
            cache["bc"] = MLPPolicy(seed=0).fit(*pairs())
        bc = cache["bc"]
        return lambda obs, k: bc.predict(features(obs))

    return make


def _nearest(model: Any, demos: Any) -> NearestDemo:
    """The single-demo baseline with the resampling of the TLFSD model it stands beside."""
    return NearestDemo(model.n_points, resample=model.resample).fit(demos.successful)


def setup_metaworld(name: str, n_s: int, n_f: int, demo_seed: int, demonstrator: str = "expert",
                    settings: dict | None = None, task: Any = None) -> tuple[Any, Any, dict]:
    """The task (``task``, or a new one), its demos, and a controller factory per method."""
    from tlfsd_torch.envs import metaworld as mw

    task = mw.MetaWorldTask(name) if task is None else task
    demos = mw.demonstrations(task, n_s, n_f, seed=demo_seed, demonstrator=demonstrator)
    settings = settings or {}
    full = TLFSD(resample="time", **settings).fit(demos.successful, demos.failed)
    so = TLFSD(resample="time", **settings).fit(demos.successful)
    nearest = _nearest(full, demos)
    bc = _bc(lambda: mw.behaviour_cloning_pairs(demos))
    return task, demos, {
        "tlfsd": lambda: mw.PlanFollower(full, demos),
        "successful_only": lambda: mw.PlanFollower(so, demos),
        "nearest_demo": lambda: mw.PlanFollower(nearest, demos),
        "gmr_mean": lambda: mw.PlanFollower(GMRMeanPlanner(so), demos),
        "straight": lambda: mw.straight_controller(task),
        "bc_mlp": lambda: bc(mw.bc_features),
        "expert": lambda: mw.expert_controller(task),
    }


def setup_maze(n_s: int, n_f: int, demo_seed: int, settings: dict | None = None, *, random_cells: bool = False,
               task: Any = None) -> tuple[Any, Any, dict]:
    """The maze task (fixed cells, or ``random_cells``: :mod:`tlfsd_torch.envs.pointmaze_random`
    with a crowd's demos), its demos, and a controller factory per method."""
    from tlfsd_torch.envs import pointmaze as pm
    from tlfsd_torch.envs import pointmaze_random as pr

    if random_cells:
        task = pr.RandomCellsMazeTask() if task is None else task
        demos = pr.crowd_maze_demonstrations(task, n_s, n_f, seed=demo_seed)
    else:
        task = pm.PointMazeTask() if task is None else task
        demos = pm.maze_demonstrations(task, n_s, n_f, seed=demo_seed)
    settings = settings or {}
    full = TLFSD(**settings).fit(demos.successful, demos.failed)
    so = TLFSD(**settings).fit(demos.successful)
    nearest = _nearest(full, demos)

    def pairs() -> tuple[np.ndarray, np.ndarray]:   # (observation (6,), action (2,)) of the successful demos
        eps = [e for e in demos.episodes if e.label]
        X = np.concatenate([np.c_[e.xy[:-1], e.vel[:-1], np.tile(e.goal, (len(e.actions), 1))] for e in eps])
        return X, np.concatenate([e.actions for e in eps])

    bc = _bc(pairs)
    return task, demos, {
        "tlfsd": lambda: pm.MazePlanFollower(full, demos),
        "successful_only": lambda: pm.MazePlanFollower(so, demos),
        "nearest_demo": lambda: pm.MazePlanFollower(nearest, demos),
        "gmr_mean": lambda: pm.MazePlanFollower(GMRMeanPlanner(so), demos),
        "straight": lambda: pm.straight_controller(),
        "bc_mlp": lambda: bc(lambda obs: obs),
    }


def _export(name: str, demos: Any, root: Path) -> None:
    """The task's demos as a LeRobot dataset at the env's own rate (MetaWorld 80 Hz, PointMaze 100 Hz)."""
    from tlfsd_torch.envs.demonstrators import export_demonstrations
    from tlfsd_torch.envs.metaworld import export_metaworld_demos

    if name in (MAZE, MAZE_RANDOM):
        export_demonstrations(demos, root, f"tlfsd_torch/{name}", fps=100, overwrite=True,
                              tasks=[f"{name}: {k}" for k in demos.kinds], names=["x", "y"])
    else:
        export_metaworld_demos(demos, root, f"tlfsd_torch/{name}", overwrite=True)


def evaluate(task: Any, make: Any, episodes: int) -> dict:
    """Run ``make()`` (a fresh controller) on seeds ``0 .. episodes-1``; rates, how the failures
    split, and wall time."""
    t0 = time.perf_counter()
    eps = [task.run(make(), seed) for seed in range(episodes)]
    failed = [e for e in eps if not e.label]
    return {"success": float(np.mean([e.label for e in eps])), "env_success": float(np.mean([e.success for e in eps])),
            "wall_contact": float(np.mean([e.wall_contact for e in eps])), "eval_s": time.perf_counter() - t0,
            "failed_seeds": [e.seed for e in failed],
            "failures": {"contact_env_success": sum(e.success and e.wall_contact for e in failed),
                         "env_failure_no_contact": sum(not e.success and not e.wall_contact for e in failed),
                         "env_failure_and_contact": sum(not e.success and e.wall_contact for e in failed)}}


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--tasks", default=",".join(DEFAULT_TASKS),
                    help=f"comma list of {METAWORLD + (MAZE, MAZE_RANDOM)}")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--successful", type=int, default=5, help="successful demos per task")
    ap.add_argument("--failed", type=int, default=5, help="failed demos per task")
    ap.add_argument("--demo-seed", type=int, default=1000)
    ap.add_argument("--demo-seeds", default=None,
                    help="comma list of demo seeds (e.g. 4000,5000,6000): every task at each, with a table per "
                         "seed and the mean and min over seeds; overrides --demo-seed")
    ap.add_argument("--demonstrator", choices=("expert", "careful", "crowd"), default="expert",
                    help="MetaWorld's demos: the scripted expert, a careful person (the expert's route "
                         "with a 0-6 cm margin), or a crowd (over the wall or round either end, 0-10 cm "
                         "margins); see metaworld.demonstrations (pointmaze-random always has a crowd)")
    ap.add_argument("--smoothness", type=lambda v: v if v == "auto" else float(v), default=None,
                    help="TLFSD's smoothness for both TLFSD models (default: the library's)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--details", type=Path, default=None)
    ap.add_argument("--export", type=Path, default=None,
                    help="also write each task's demos as a LeRobot dataset under this folder")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--mem-gb", type=float, default=8.0,
                    help="address-space cap: a run over it fails, not the machine")
    return ap


def run_task(name: str, demo_seed: int, args: argparse.Namespace, methods: list[str], settings: dict,
             tasks: dict, label: str = "") -> tuple[dict, dict]:
    """Demos at ``demo_seed``, fits, and every method's evaluation on one task: ``(rates, details)``.

    ``tasks`` keeps the env of each task across demo seeds; ``label`` prefixes the progress lines."""
    t0 = time.perf_counter()
    if name in (MAZE, MAZE_RANDOM):
        task, demos, makers = setup_maze(args.successful, args.failed, demo_seed, settings,
                                         random_cells=name == MAZE_RANDOM, task=tasks.get(name))
    elif name in METAWORLD:
        task, demos, makers = setup_metaworld(name, args.successful, args.failed, demo_seed, args.demonstrator,
                                              settings, task=tasks.get(name))
    else:
        raise SystemExit(f"unknown task {name!r}")
    tasks[name] = task
    setup_s = time.perf_counter() - t0
    if args.export is not None:
        _export(name, demos, args.export / name / str(demo_seed) if label else args.export / name)
    n_s = sum(demos.labels)
    details = {"demos": {"successful": n_s, "failed": len(demos) - n_s, "kinds": list(demos.kinds),
                         "labels": [bool(v) for v in demos.labels]},
               "setup_s": setup_s, "settings": settings, "methods": {}}
    rates: dict[str, float] = {}
    for m in methods:
        if m not in makers:
            continue
        r = evaluate(task, makers[m], args.episodes)
        rates[m] = r["success"]
        details["methods"][m] = r
        print(f"{name:20s} {label}{m:16s} success {100 * r['success']:5.1f}%  env {100 * r['env_success']:5.1f}%  "
              f"contact {100 * r['wall_contact']:5.1f}%  {r['eval_s']:6.1f} s", file=sys.stderr)
    return rates, details


def main(argv: list[str] | None = None) -> dict:
    args = _parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    cap = int(args.mem_gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    methods = [m for m in args.methods.split(",") if m]
    settings = {} if args.smoothness is None else {"smoothness": args.smoothness}
    multi = args.demo_seeds is not None
    seeds = [int(v) for v in args.demo_seeds.split(",") if v] if multi else [args.demo_seed]
    if not seeds:
        raise SystemExit("--demo-seeds names no seed")
    per: dict[str, dict[int, tuple[dict, dict]]] = {}
    tasks: dict[str, Any] = {}
    for name in [t for t in args.tasks.split(",") if t]:
        per[name] = {seed: run_task(name, seed, args, methods, settings, tasks, f"seed {seed} " if multi else "")
                     for seed in seeds}
    if multi:
        out, details = summarise(per), {t: {str(s): d for s, (_, d) in v.items()} for t, v in per.items()}
        _seed_tables(per, args.episodes)
        _summary_tables(out, per)
    else:
        out = {t: v[seeds[0]][0] for t, v in per.items()}
        details = {t: v[seeds[0]][1] for t, v in per.items()}
        _table(out, details, args.episodes)
    for path, obj in ((args.json, out), (args.details, details)):
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(obj, indent=2))
    return details


def summarise(per: dict) -> dict:
    """``{task: {method: {"mean", "min", "per_seed": {seed: rate}}}}`` from the per-seed rates."""
    out: dict[str, dict] = {}
    for task, by_seed in per.items():
        out[task] = {}
        for m in METHODS:
            rates = {str(s): r[m] for s, (r, _) in by_seed.items() if m in r}
            if rates:
                v = list(rates.values())
                out[task][m] = {"mean": float(np.mean(v)), "min": float(np.min(v)), "per_seed": rates}
    return out


def _cell(r: dict) -> str:
    c = f"{100 * r['success']:.0f}%"
    if abs(r["env_success"] - r["success"]) > 1e-9:
        c += f" ({100 * r['env_success']:.0f}%)"
    return c


def _seed_tables(per: dict, episodes: int) -> None:
    methods = [m for m in METHODS if any(m in r for v in per.values() for r, _ in v.values())]
    print(f"\nsuccess per demo seed over {episodes} episodes (seeds 0..{episodes - 1}); env success without the "
          "contact rule in brackets where it differs\n")
    print("| task | demo seed | demos (succ. + failed) | " + " | ".join(methods) + " | wall time |")
    print("|---" * (len(methods) + 4) + "|")
    for task, by_seed in per.items():
        for seed, (rates, d) in by_seed.items():
            cells = [_cell(d["methods"][m]) if m in rates else "" for m in methods]
            wall = d["setup_s"] + sum(r["eval_s"] for r in d["methods"].values())
            dm = d["demos"]
            print(f"| {task} | {seed} | {dm['successful']} + {dm['failed']} | " + " | ".join(cells)
                  + f" | {wall:.0f} s |")


def _summary_tables(out: dict, per: dict) -> None:
    methods = [m for m in METHODS if any(m in v for v in out.values())]
    n = {t: len(v) for t, v in per.items()}
    print("\nmean (min) success over the demo seeds\n")
    print("| task | demo seeds | " + " | ".join(methods) + " |")
    print("|---" * (len(methods) + 2) + "|")
    for task, by_m in out.items():
        cells = [f"{100 * by_m[m]['mean']:.1f}% ({100 * by_m[m]['min']:.0f}%)" if m in by_m else "" for m in methods]
        print(f"| {task} | {n[task]} | " + " | ".join(cells) + " |")
    print("\nfailed episodes summed over the demo seeds: wall contact with env success / env failure without "
          "contact / both\n")
    print("| task | " + " | ".join(methods) + " |")
    print("|---" * (len(methods) + 1) + "|")
    for task, by_seed in per.items():
        cells = []
        for m in methods:
            fs = [d["methods"][m]["failures"] for _, d in by_seed.values() if m in d["methods"]]
            k = ("contact_env_success", "env_failure_no_contact", "env_failure_and_contact")
            cells.append(" / ".join(str(sum(f[key] for f in fs)) for key in k) if fs else "")
        print(f"| {task} | " + " | ".join(cells) + " |")


def _table(out: dict, details: dict, episodes: int) -> None:
    methods = [m for m in METHODS if any(m in v for v in out.values())]
    print(f"\nsuccess over {episodes} episodes (seeds 0..{episodes - 1}); env success without the contact rule "
          "in brackets where it differs\n")
    print("| task | demos (succ. + failed) | " + " | ".join(methods) + " | wall time |")
    print("|---" * (len(methods) + 3) + "|")
    for task, rates in out.items():
        d = details[task]
        cells = [_cell(d["methods"][m]) if m in rates else "" for m in methods]
        wall = d["setup_s"] + sum(r["eval_s"] for r in d["methods"].values())
        dm = d["demos"]
        print(f"| {task} | {dm['successful']} + {dm['failed']} | " + " | ".join(cells) + f" | {wall:.0f} s |")


if __name__ == "__main__":
    main()
