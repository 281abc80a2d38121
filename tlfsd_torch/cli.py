"""Command line of tlfsd_torch: ``python -m tlfsd_torch SUBCOMMAND ...`` (also installed as ``tlfsd``).

    python -m tlfsd_torch fit --dataset data/reaching_2d_obstacle --out model.safetensors
    python -m tlfsd_torch fit --dataset data/pushing_3d_drawer --columns tool.x,tool.y,tool.z --out push.safetensors
    python -m tlfsd_torch fit --dataset data/reaching_2d_obstacle --n-points 51 --policy-out out/tlfsd_policy \
        --policy-env tlfsd_torch/PointReach2D-v0   # a LeRobot policy for lerobot-eval --policy.path=out/tlfsd_policy
    python -m tlfsd_torch reproduce --model model.safetensors --start 0.1,0.22 --goal 0.6,0.2 --out traj.csv
    python -m tlfsd_torch export --model model.safetensors --from-dataset data/reaching_2d_obstacle \\
        --dataset-out out/repro --repo-id me/repro
    python -m tlfsd_torch demo [--out out]         # the paper's Fig. 1
    python -m tlfsd_torch paper ...                # the paper's experiments (tlfsd_torch.paper)

Label rules (``fit --label``): ``next.success`` (default; an episode is successful when the feature
is true on any frame), ``feature:NAME``, ``task-success:REGEX`` / ``task-failed:REGEX`` (episodes
whose task string matches are successful / failed, the others the opposite),
``episodes-success:0,2,5`` / ``episodes-failed:1,3``.

Models are saved with safetensors (:func:`tlfsd_torch.io.save_model`), never with pickle.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import sys
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .config import ResampleKind, TLFSDConfig

__all__ = ["main", "build_parser", "parse_label", "parse_point"]


class CLIError(Exception):
    """A command-line argument is wrong; printed as ``error: ...`` with exit status 2."""


# --------------------------------------------------------------------------------------------------
# argument parsing helpers
# --------------------------------------------------------------------------------------------------


def parse_point(text: str, what: str = "point") -> list[float]:
    """``"0.1,0.2[,0.3]"`` -> ``[0.1, 0.2, 0.3]``."""
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError as e:
        raise CLIError(f"{what} {text!r} is not a comma-separated list of numbers") from e
    if not vals:
        raise CLIError(f"{what} {text!r} is empty")
    return vals


def parse_via(text: str) -> tuple[int, list[float]]:
    """``"50:0.3,0.4"`` -> ``(50, [0.3, 0.4])`` (index may be negative)."""
    idx, sep, pt = text.partition(":")
    if not sep:
        raise CLIError(f"--via {text!r}: write INDEX:x,y[,z], e.g. 50:0.3,0.4")
    try:
        i = int(idx)
    except ValueError as e:
        raise CLIError(f"--via {text!r}: the index {idx!r} is not an integer") from e
    return i, parse_point(pt, "--via point")


def parse_label(text: str | None) -> Any:
    """A ``--label`` value as a label rule of :mod:`tlfsd_torch.datasets`."""
    from .datasets import EpisodeLabel, FeatureLabel, TaskLabel

    if text is None or text in ("auto", "next.success"):
        return FeatureLabel("next.success")
    kind, sep, val = text.partition(":")
    if not sep:
        raise CLIError(f"--label {text!r}: use next.success, feature:NAME, task-success:REGEX, task-failed:REGEX, "
                       "episodes-success:0,2 or episodes-failed:1,3")
    if kind == "feature":
        return FeatureLabel(val)
    if kind == "task-success":
        return TaskLabel(successful=val)
    if kind == "task-failed":
        return TaskLabel(failed=val)
    if kind in ("episodes-success", "episodes-failed"):
        try:
            ids = [int(v) for v in val.split(",") if v.strip()]
        except ValueError as e:
            raise CLIError(f"--label {text!r}: episode indices must be integers") from e
        return EpisodeLabel(successful=ids) if kind == "episodes-success" else EpisodeLabel(failed=ids)
    raise CLIError(f"--label kind {kind!r} unknown; use feature, task-success, task-failed, episodes-success "
                   "or episodes-failed")


def _parse_episodes(text: str | None) -> list[int] | None:
    """``"0-9,12"`` -> ``[0, ..., 9, 12]``."""
    if not text:
        return None
    out: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part[1:]:
                a, b = part.split("-", 1) if not part.startswith("-") else (part, part)
                out += list(range(int(a), int(b) + 1))
            elif part:
                out.append(int(part))
    except ValueError as e:
        raise CLIError(f"--episodes {text!r}: write indices and ranges, e.g. 0-9,12") from e
    return out


def _parse_range(text: str | None) -> tuple[float | None, float | None] | None:
    """``"0.5:3"`` -> ``(0.5, 3.0)``; either side may be empty."""
    if not text:
        return None
    a, sep, b = text.partition(":")
    if not sep:
        raise CLIError(f"--time-range {text!r}: write T0:T1 in seconds (either may be empty)")
    try:
        return (float(a) if a else None, float(b) if b else None)
    except ValueError as e:
        raise CLIError(f"--time-range {text!r}: not numbers") from e


def _n_components(text: str) -> int | str:
    return "bic" if text == "bic" else int(text)


def _smoothness(text: str) -> float | str:
    return "auto" if text == "auto" else float(text)


# the model settings that ``fit`` exposes: name -> (argparse type, help); the defaults (and the
# choices of the string settings) are TLFSDConfig's, so they cannot drift from the library's
_FIT_SETTINGS: dict[str, tuple[Callable[[str], Any] | None, str]] = {
    "n_points": (int, "points per reproduction"),
    "n_components": (_n_components, "GMM components, or bic"),
    "smoothness": (_smoothness, "scale-free smoothness, or auto (chosen from the demos per mode)"),
    "failure_strength": (float, "fix eta = f * eta* (0 <= f < 1); default: the divergence budget chooses eta"),
    "divergence_budget": (float, "trust-region budget"),
    "resample": (None, "how demonstrations are resampled to n_points"),
}
_SETTING_CHOICES: dict[str, tuple[str, ...]] = {"resample": typing.get_args(ResampleKind)}


def _add_model_settings(p: argparse.ArgumentParser) -> None:
    """``--n-points``, ``--smoothness``, ...: one option per :data:`_FIT_SETTINGS` entry, defaults from TLFSDConfig."""
    defaults = {f.name: f.default for f in dataclasses.fields(TLFSDConfig)}
    for name, (kind, text) in _FIT_SETTINGS.items():
        default = defaults[name]
        extra: dict[str, Any] = {"type": kind} if kind is not None else {"choices": _SETTING_CHOICES[name]}
        shown = f"{text} (default {default})" if default is not None else text
        p.add_argument("--" + name.replace("_", "-"), default=default, help=shown, **extra)


def _add_dataset_args(p: argparse.ArgumentParser, flag: str = "--dataset") -> None:
    p.add_argument("--repo-id", default=None, help="repository id of the dataset (a label for a local root)")
    p.add_argument("--feature", default="observation.state", help="per-frame feature with positions")
    p.add_argument("--columns", default=None,
                   help="entries of the feature: a slice 0:3, indices 0,2 or names x,y (default: all)")


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of every subcommand."""
    parser = argparse.ArgumentParser(prog="python -m tlfsd_torch", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)

    p = sub.add_parser("demo", help="run the paper's Fig. 1 experiment, print a table and write its figure")
    p.add_argument("--out", default="out", help="folder for the figure (default: out)")

    sub.add_parser("paper", help="the paper's experiments (tlfsd_torch.paper; arguments are passed on)",
                   add_help=False)

    p = sub.add_parser("fit", help="fit a TLFSD model on a LeRobot dataset and save it (safetensors)")
    p.add_argument("--dataset", required=True, help="LeRobot v3.0 dataset root (holds meta/ and data/)")
    _add_dataset_args(p)
    p.add_argument("--label", default="next.success", help="label rule (see the top of --help)")
    p.add_argument("--episodes", default=None, help="only these episodes, e.g. 0-9,12")
    p.add_argument("--time-range", default=None, help="keep frames with T0 <= t <= T1 seconds, e.g. 0.5:3")
    p.add_argument("--drop-nonfinite", action="store_true", help="skip episodes with NaN/inf instead of failing")
    _add_model_settings(p)
    p.add_argument("--device", default=None, help="torch device (default cpu)")
    p.add_argument("--out", default=None, help="model file to write (.safetensors); --out or --policy-out is needed")
    p.add_argument("--policy-out", default=None, metavar="DIR",
                   help="also write a LeRobot policy checkpoint (type tlfsd, with its processors) that "
                        "lerobot-eval --policy.path=DIR loads (needs lerobot and the lerobot_policy_tlfsd plugin)")
    p.add_argument("--policy-env", default=None, metavar="ENV_ID",
                   help="gymnasium env id (e.g. tlfsd_torch/PointReach2D-v0) whose goal and horizon the policy takes")
    p.add_argument("--policy-goal", default=None, metavar="x,y[,z]",
                   help="goal state of the policy (default: --policy-env's goal, else the dataset's "
                        "tlfsd_task.json goal, else the mean last position of the successful episodes)")
    p.add_argument("--policy-horizon", type=int, default=None,
                   help="env steps of the nominal motion (default: --policy-env's horizon, else n_points - 1)")
    p.add_argument("--policy-replan-every", type=int, default=None, help="re-plan every this many steps")
    _add_progress_arg(p)

    p = sub.add_parser("reproduce", help="reproduce a trajectory from a saved model")
    p.add_argument("--model", required=True, help="model file written by fit")
    p.add_argument("--start", default=None, help="start point x,y[,z]")
    p.add_argument("--goal", default=None, help="goal point x,y[,z]")
    p.add_argument("--via", action="append", default=[], help="via point INDEX:x,y[,z] (repeatable)")
    p.add_argument("--out", default=None, help="write the trajectory to .csv or .npy (default: CSV on stdout)")
    p.add_argument("--device", default=None)

    p = sub.add_parser("export", help="reproduce from many starts and write the reproductions as a LeRobot dataset")
    p.add_argument("--model", required=True, help="model file written by fit")
    p.add_argument("--dataset-out", required=True, help="new dataset folder")
    p.add_argument("--repo-id", default="local/tlfsd_reproductions", help="repository id stored in the new dataset")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--starts", default=None,
                     help=".csv/.npy with one row per reproduction: n columns (start) or 2n (start, goal)")
    src.add_argument("--from-dataset", default=None,
                     help="a LeRobot dataset: reproduce from each episode's first to its last position")
    p.add_argument("--feature", default="observation.state", help="positions feature of --from-dataset")
    p.add_argument("--columns", default=None, help="its entries (as for fit)")
    p.add_argument("--goal", default=None, help="common goal x,y[,z] (when --starts has only starts)")
    p.add_argument("--fps", type=int, default=30, help="frames per second of the new dataset (default 30)")
    p.add_argument("--task", default="tlfsd reproduction", help="task string of every episode")
    p.add_argument("--label", choices=("successful", "failed"), default="successful",
                   help="next.success of the exported episodes (default successful)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing LeRobot dataset at --dataset-out")
    p.add_argument("--device", default=None)
    _add_progress_arg(p)
    return parser


def _add_progress_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bars (they go to stderr; on by default)")


# --------------------------------------------------------------------------------------------------
# subcommands
# --------------------------------------------------------------------------------------------------


def _fit(args: argparse.Namespace) -> int:
    import time

    from .datasets import load_labelled_episodes, parse_columns
    from .io import save_model
    from .model import TLFSD

    if not args.out and not args.policy_out:
        raise CLIError("fit: give --out FILE (a model file), --policy-out DIR (a LeRobot policy), or both")
    kwargs: dict[str, Any] = {name: getattr(args, name) for name in _FIT_SETTINGS}
    if args.device:
        kwargs["device"] = args.device
    model = TLFSD(**kwargs)
    print(f"loading {args.dataset} ...", file=sys.stderr)
    t0 = time.perf_counter()
    eps = load_labelled_episodes(args.dataset, args.repo_id, feature=args.feature, columns=parse_columns(args.columns),
                                 label=parse_label(args.label), episodes=_parse_episodes(args.episodes),
                                 time_range=_parse_range(args.time_range),
                                 nonfinite="drop" if args.drop_nonfinite else "raise", dtype=model.dtype,
                                 device=model.device, progress=args.progress)
    t1 = time.perf_counter()
    print(f"loaded {len(eps.successful)} successful and {len(eps.failed)} failed episodes in {t1 - t0:.1f} s; "
          "fitting ...", file=sys.stderr)
    model.fit(successful=eps.successful, failed=eps.failed, progress=args.progress)
    print(f"fitted in {time.perf_counter() - t1:.1f} s", file=sys.stderr)
    written = []
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        meta = {"dataset": str(Path(args.dataset).resolve()), "repo_id": eps.repo_id, "feature": eps.feature,
                "columns": json.dumps(eps.names or eps.columns), "fps": repr(eps.fps),
                "successful_episodes": json.dumps(eps.successful_episodes),
                "failed_episodes": json.dumps(eps.failed_episodes)}
        save_model(model, out, metadata=meta)
        written.append(str(out))
    if args.policy_out:
        written.append(_write_policy(model, eps, args))
    print(f"fitted on {len(eps.successful)} successful and {len(eps.failed)} failed episodes "
          f"(n={eps.n_dims}, columns {eps.names or eps.columns}); wrote {', '.join(written)}")
    return 0


def _policy_goal_horizon(model: Any, eps: Any, args: argparse.Namespace) -> tuple[list[float], int, str]:
    """The policy's goal and horizon: explicit options, else ``--policy-env``'s, else from the data."""
    goal = parse_point(args.policy_goal, "--policy-goal") if args.policy_goal else None
    horizon = args.policy_horizon
    source = "--policy-goal" if goal is not None else ""
    if args.policy_env and (goal is None or horizon is None):
        try:
            import gymnasium as gym

            import tlfsd_torch.envs  # noqa: F401  (registers the tlfsd_torch/... ids)
        except ImportError as e:
            raise CLIError(f"--policy-env needs gymnasium ({e})") from e
        try:
            env = gym.make(args.policy_env)
        except gym.error.Error as e:
            raise CLIError(f"--policy-env {args.policy_env!r}: {e}") from e
        try:
            u = env.unwrapped
            if goal is None:
                goal, source = [float(v) for v in np.asarray(u.goal, dtype=np.float64).reshape(-1)], args.policy_env
            if horizon is None:
                horizon = int(u.horizon)
        finally:
            env.close()
    scene = Path(args.dataset) / "tlfsd_task.json"  # the project's generated datasets record their goal
    if goal is None and scene.is_file() and "goal" in (meta := json.loads(scene.read_text())):
        goal, source = [float(v) for v in meta["goal"]], f"{scene}"
    if goal is None:
        # the goal the successful demonstrations reach: the mean of their last positions
        goal = [float(v) for v in np.mean([np.asarray(X[-1].cpu(), dtype=np.float64) for X in eps.successful], 0)]
        source = "mean last position of the successful episodes"
    if horizon is None:
        horizon = int(model.n_points) - 1
    if horizon < 1:
        raise CLIError(f"--policy-horizon must be >= 1, got {horizon}")
    if len(goal) != int(model.n_dims_):
        raise CLIError(f"the policy goal has {len(goal)} values but the model is {int(model.n_dims_)}-D")
    return goal, horizon, source


def _write_policy(model: Any, eps: Any, args: argparse.Namespace) -> str:
    """Write a LeRobot ``tlfsd`` policy checkpoint (config, weights, processors) to ``--policy-out``."""
    goal, horizon, source = _policy_goal_horizon(model, eps, args)
    try:
        from .policies.lerobot_policy import TLFSDLeRobotPolicy
    except ImportError as e:
        raise CLIError(f"--policy-out needs lerobot ({e})") from e
    # saved for the CPU; lerobot-eval --policy.device=... moves it
    policy = TLFSDLeRobotPolicy.from_model(model, goal, horizon=horizon, replan_every=args.policy_replan_every,
                                           device="cpu")
    out = Path(args.policy_out)
    out.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(out)
    print(f"policy: goal {goal} ({source}), horizon {horizon} steps", file=sys.stderr)
    return f"{out} (LeRobot policy, lerobot-eval --policy.path={out})"


def _load(path: str, device: str | None) -> Any:
    from .io import load_model

    if not Path(path).is_file():
        raise CLIError(f"no model file at {path!r} (write one with: python -m tlfsd_torch fit ... --out {path})")
    return load_model(path, device=device)


def _write_traj(X: np.ndarray, out: str | None) -> None:
    if out is None:
        np.savetxt(sys.stdout, X, delimiter=",", fmt="%.9g")
        return
    p = Path(out)
    p.parent.mkdir(parents=True, exist_ok=True)
    if p.suffix == ".npy":
        np.save(p, X, allow_pickle=False)
    elif p.suffix in (".csv", ".txt"):
        np.savetxt(p, X, delimiter=",", fmt="%.17g")
    else:
        raise CLIError(f"--out {out!r}: use a .csv or .npy file")


def _reproduce(args: argparse.Namespace) -> int:
    import torch

    model = _load(args.model, args.device)
    cons: dict[int, Any] = {}
    if args.start:
        cons[0] = parse_point(args.start, "--start")
    for v in args.via:
        i, pt = parse_via(v)
        cons[i] = pt
    if args.goal:
        cons[-1] = parse_point(args.goal, "--goal")
    X, info = model.reproduce({k: torch.tensor(v, dtype=torch.float64) for k, v in cons.items()} or None,
                              return_info=True)
    _write_traj(X.detach().cpu().numpy(), args.out)
    summary = {k: float(v) for k, v in info.items() if k in ("eta", "eta_critical", "constraint_error")
               and torch.as_tensor(v).numel() == 1}
    if args.out:
        print(f"wrote {X.shape[0]} points to {args.out} {json.dumps(summary)}")
    else:
        print(json.dumps(summary), file=sys.stderr)
    return 0


def _read_starts(path: str) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise CLIError(f"--starts {path!r}: no such file")
    A = np.load(p, allow_pickle=False) if p.suffix == ".npy" else np.loadtxt(p, delimiter=",", ndmin=2)
    return np.atleast_2d(np.asarray(A, dtype=np.float64))


def _export(args: argparse.Namespace) -> int:
    import torch
    from tqdm.auto import tqdm

    from .datasets import export_dataset, load_labelled_episodes, parse_columns

    model = _load(args.model, args.device)
    n = int(model.n_dims_)
    if args.from_dataset:
        eps = load_labelled_episodes(args.from_dataset, feature=args.feature, columns=parse_columns(args.columns),
                                     progress=args.progress)
        items = eps.episodes()
        S = np.stack([X[0].cpu().numpy() for _, X, _ in items])
        G = np.stack([X[-1].cpu().numpy() for _, X, _ in items])
    else:
        A = _read_starts(args.starts)
        if A.shape[1] == 2 * n:
            S, G = A[:, :n], A[:, n:]
        elif A.shape[1] == n:
            if not args.goal:
                raise CLIError(f"--starts has {n} columns (starts only): give --goal too, or 2n={2 * n} columns")
            S, G = A, np.broadcast_to(np.asarray(parse_point(args.goal, "--goal")), A.shape)
        else:
            raise CLIError(f"--starts has {A.shape[1]} columns; the model is {n}-D: give {n} or {2 * n}")
    if S.shape[1] != n or G.shape[1] != n:
        raise CLIError(f"starts/goals have {S.shape[1]} coordinates but the model is {n}-D (check --columns)")
    out = []
    # one batched solve per chunk: a chunk shares the factorisation, the bar shows progress
    chunk = 256
    for i in tqdm(range(0, S.shape[0], chunk), desc="reproduce", disable=not args.progress or S.shape[0] <= chunk):
        s = torch.as_tensor(S[i:i + chunk], dtype=torch.float64)
        g = torch.as_tensor(np.ascontiguousarray(G[i:i + chunk]), dtype=torch.float64)
        X = model.reproduce({0: s, -1: g})
        out.append(X.detach().cpu().numpy().reshape(s.shape[0], -1, n))
    Xs = np.concatenate(out)
    root = export_dataset(args.dataset_out, args.repo_id, list(Xs), args.label == "successful", fps=args.fps,
                          tasks=args.task, overwrite=args.overwrite, progress=args.progress)
    print(f"wrote {Xs.shape[0]} reproductions of {Xs.shape[1]} frames at {args.fps} fps to {root}")
    return 0


def _paper(rest: list[str]) -> int:
    try:
        mod = importlib.import_module("tlfsd_torch.paper")
    except ModuleNotFoundError as e:
        if e.name not in ("tlfsd_torch.paper",):
            raise
        print("error: the paper subcommand needs tlfsd_torch.paper, which this installation does not have yet",
              file=sys.stderr)
        return 2
    if not hasattr(mod, "main"):
        print("error: tlfsd_torch.paper has no main(argv) function", file=sys.stderr)
        return 2
    rc = mod.main(rest)
    return int(rc or 0)


def main(argv: list[str] | None = None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "paper":
        return _paper(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    from .errors import TLFSDError

    try:
        if args.cmd == "demo":
            from .demo import run_demo

            run_demo(args.out)
            return 0
        if args.cmd == "fit":
            return _fit(args)
        if args.cmd == "reproduce":
            return _reproduce(args)
        if args.cmd == "export":
            return _export(args)
    except (CLIError, TLFSDError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.cmd!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
