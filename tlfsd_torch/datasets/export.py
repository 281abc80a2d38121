"""Exporting: trajectories and their labels written as a LeRobot v3.0 dataset through lerobot's own
writer (the layout is in the :mod:`tlfsd_torch.datasets` docstring)."""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from torch import Tensor

from ..errors import DimensionMismatchError, InputError, NoDemonstrationsError, NonFiniteInputError, TooFewPointsError
from .lerobot_compat import cached_task_index, lean_episode_saves, lerobot_dataset_class, quiet_datasets

__all__ = ["default_names", "export_dataset"]


def default_names(n: int) -> list[str]:
    """Entry names of an ``n``-D position: ``x, y[, z]``, or ``x0 .. x{n-1}`` beyond 3."""
    return ["x", "y", "z"][:n] if n <= 3 else [f"x{i}" for i in range(n)]


def _as_arrays(items: Any, what: str) -> list[np.ndarray]:
    if isinstance(items, Tensor | np.ndarray) and getattr(items, "ndim", 0) == 3:
        items = list(items)
    if isinstance(items, Tensor | np.ndarray) and getattr(items, "ndim", 0) == 2:
        items = [items]
    out = []
    for i, X in enumerate(items):
        A = X.detach().cpu().numpy() if isinstance(X, Tensor) else np.asarray(X)
        A = A.astype(np.float64, copy=False)
        if A.ndim != 2:
            raise InputError(f"{what} {i} has shape {A.shape}; expected (T_i, n)")
        if A.shape[0] < 2:
            raise TooFewPointsError(f"{what} {i} has {A.shape[0]} frame(s); an episode needs at least 2")
        if not np.isfinite(A).all():
            raise NonFiniteInputError(f"{what} {i} holds NaN or inf; a dataset must not store them")
        out.append(A)
    return out


def export_dataset(
    root: str | Path,
    repo_id: str,
    episodes: Any,
    labels: bool | Sequence[bool],
    *,
    fps: int = 30,
    tasks: str | Sequence[str] | None = None,
    joints: Any = None,
    names: Sequence[str] | None = None,
    joint_names: Sequence[str] | None = None,
    joints_feature: str = "observation.joints",
    robot_type: str | None = None,
    success_frames: str = "last",
    overwrite: bool = False,
    progress: bool = False,
) -> Path:
    """Write trajectories (demonstrations or reproductions) and their labels as a LeRobot v3.0 dataset.

    One episode per trajectory, through ``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` /
    ``finalize`` (no videos); the features written per frame are listed under "Exported layout" in the
    docstring of :mod:`tlfsd_torch.datasets`.

    Parameters
    ----------
    root : str or Path
        New dataset folder (must not exist, or be empty; ``overwrite=True`` replaces an existing
        LeRobot dataset there, and nothing else).
    repo_id : str
        Repository id stored in the dataset (e.g. ``"me/tlfsd_reproductions"``).
    episodes : sequence of array-likes (T_i, n), or array-like (M, T, n)
        Positions, in any unit (float64 values are rounded to float32).
    labels : bool or sequence of bool
        True = successful, one per episode (a single bool applies to all).
    fps : int
        Frames per second (lerobot stores an int).
    tasks : str or sequence of str, optional
        Task string per episode; default ``"successful demonstration"`` / ``"failed demonstration"``.
    joints : sequence of array-likes (T_i, J), optional
        Joint angles (rad) of each episode, same lengths as ``episodes`` (e.g. from the UR5e IK).
    names, joint_names : sequence of str, optional
        Entry names of the state (default ``x, y, z``) and of the joints (default ``joint_0 ..``).
    joints_feature : str
        Feature name of the joints.
    robot_type : str, optional
        Stored in ``meta/info.json`` (e.g. ``"ur5e"``).
    success_frames : {"last", "all"}
        Where ``next.success`` is true in a successful episode.
    overwrite : bool
        Replace an existing LeRobot dataset at ``root``.
    progress : bool
        Show a tqdm bar over episodes.

    Returns
    -------
    Path
        ``root``. Open it with ``LeRobotDataset(repo_id, root=root)`` or :func:`load_labelled_episodes`.
    """
    if success_frames not in ("last", "all"):
        raise InputError(f"success_frames must be 'last' or 'all', got {success_frames!r}")
    plan = _export_plan(episodes, labels, tasks, names, joints, joint_names, joints_feature, fps)
    root = _fresh_root(root, overwrite)
    cls = lerobot_dataset_class()
    with quiet_datasets(), lean_episode_saves():
        ds = cls.create(repo_id, fps=int(fps), features=plan.features(), root=root, robot_type=robot_type,
                        use_videos=False)
        try:
            with cached_task_index(ds):
                _write_episodes(ds, plan, success_frames, progress)
        finally:
            ds.finalize()
    return root


@dataclass
class _ExportPlan:
    """The validated inputs of :func:`export_dataset`: one entry per episode in each list."""

    positions: list[np.ndarray]  # (T_i, n) float64
    labels: list[bool]
    tasks: list[str]
    names: list[str]
    joints: list[np.ndarray] | None  # (T_i, J) float64
    joint_names: list[str] | None
    joints_feature: str

    def features(self) -> dict[str, dict[str, Any]]:
        """The LeRobot feature specs (shapes are tuples: lerobot 0.4.4 compares them with tuples, rejects lists)."""
        n = len(self.names)
        features: dict[str, dict[str, Any]] = {
            "observation.state": {"dtype": "float32", "shape": (n,), "names": self.names},
            "action": {"dtype": "float32", "shape": (n,), "names": self.names},
            "next.success": {"dtype": "bool", "shape": (1,), "names": None},
            "next.done": {"dtype": "bool", "shape": (1,), "names": None},
        }
        if self.joints is not None:
            features[self.joints_feature] = {"dtype": "float32", "shape": (len(self.joint_names),),
                                             "names": self.joint_names}
        return features


def _export_plan(episodes: Any, labels: Any, tasks: Any, names: Any, joints: Any, joint_names: Any,
                 joints_feature: str, fps: Any) -> _ExportPlan:
    """Check and normalise :func:`export_dataset`'s arguments (raises the errors it documents)."""
    X_list = _as_arrays(episodes, "episode")
    if not X_list:
        raise NoDemonstrationsError("export_dataset got no episodes to write")
    M = len(X_list)
    n = X_list[0].shape[1]
    bad = [i for i, X in enumerate(X_list) if X.shape[1] != n]
    if bad:
        raise DimensionMismatchError(f"episodes {bad} do not have n={n} coordinates like episode 0")
    labs = [bool(labels)] * M if isinstance(labels, bool | np.bool_) else [bool(v) for v in labels]
    if len(labs) != M:
        raise InputError(f"{len(labs)} labels for {M} episodes; give one label per episode")
    if tasks is None:
        task_list = ["successful demonstration" if ok else "failed demonstration" for ok in labs]
    elif isinstance(tasks, str):
        task_list = [tasks] * M
    else:
        task_list = [str(t) for t in tasks]
        if len(task_list) != M:
            raise InputError(f"{len(task_list)} task strings for {M} episodes")
    names = list(names) if names is not None else default_names(n)
    if len(names) != n:
        raise InputError(f"{len(names)} names for a state of size {n}")
    J_list = None
    if joints is not None:
        J_list = _as_arrays(joints, "joints of episode")
        if len(J_list) != M or any(J.shape[0] != X.shape[0] for J, X in zip(J_list, X_list, strict=True)):
            raise InputError("joints must hold one (T_i, J) array per episode, with the same T_i as the positions")
        nj = J_list[0].shape[1]
        joint_names = list(joint_names) if joint_names is not None else [f"joint_{i}" for i in range(nj)]
        if len(joint_names) != nj:
            raise InputError(f"{len(joint_names)} joint names for {nj} joints")
    if int(fps) != fps or fps <= 0:
        raise InputError(f"fps must be a positive integer (lerobot stores an int), got {fps!r}")
    return _ExportPlan(X_list, labs, task_list, names, J_list, joint_names, joints_feature)


def _fresh_root(root: str | Path, overwrite: bool) -> Path:
    """``root`` as a Path that does not exist (lerobot creates the folder itself and refuses an existing one)."""
    root = Path(root).expanduser()
    if root.exists():
        if overwrite and (root / "meta" / "info.json").is_file():
            shutil.rmtree(root)
        elif root.is_dir() and not any(root.iterdir()):
            root.rmdir()
        else:
            raise InputError(f"{str(root)!r} already exists; choose a new folder"
                             + (" (overwrite=True only replaces a LeRobot dataset)" if overwrite else
                                " or pass overwrite=True to replace a LeRobot dataset there"))
    return root


def _write_episodes(ds: Any, plan: _ExportPlan, success_frames: str, progress: bool) -> None:
    """Add every frame of every episode to the open dataset ``ds`` and save each episode."""
    from tqdm.auto import tqdm

    for i in tqdm(range(len(plan.positions)), desc="export", disable=not progress, leave=False):
        X = plan.positions[i].astype(np.float32)
        T = X.shape[0]
        A = np.concatenate([X[1:], X[-1:]])
        J = None if plan.joints is None else plan.joints[i].astype(np.float32)
        for t in range(T):
            last = t == T - 1
            frame = {
                "observation.state": X[t],
                "action": A[t],
                "next.success": np.array([plan.labels[i] and (last or success_frames == "all")]),
                "next.done": np.array([last]),
                "task": plan.tasks[i],
            }
            if J is not None:
                frame[plan.joints_feature] = J[t]
            ds.add_frame(frame)
        ds.save_episode()
