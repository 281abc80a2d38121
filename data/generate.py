"""Regenerate the LeRobot datasets in this folder, bit for bit, from fixed seeds.

    .venv/bin/python data/generate.py              # rewrite every dataset in data/
    .venv/bin/python data/generate.py --out DIR    # write them under DIR instead
    .venv/bin/python data/generate.py --check      # also: open with LeRobotDataset, load, fit TLFSD, report

Every number comes from ``numpy.random.default_rng(SEED)`` (float64), is rounded to float32 when
written, and is written through ``tlfsd_torch.datasets.export_dataset`` (LeRobotDataset.create /
add_frame / save_episode / finalize). Each dataset folder also holds ``tlfsd_task.json``: the hidden
obstacle (a :class:`tlfsd_torch.geometry.Box`), the novel starts and the goal used to test reproductions.
That file is ours; lerobot ignores it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # run from a checkout without installing

from tlfsd_torch.datasets import export_dataset  # noqa: E402
from tlfsd_torch.geometry import Box  # noqa: E402
from tlfsd_torch.tasks import Task  # noqa: E402

REACHING = "reaching_2d_obstacle"
PUSHING = "pushing_3d_drawer"
NAMES = (REACHING, PUSHING)


# --------------------------------------------------------------------------------------------------
# human-like timing and noise
# --------------------------------------------------------------------------------------------------


def _timing(rng: np.random.Generator, T: int) -> np.ndarray:
    """Path parameter ``s(t)`` in [0, 1] at T frames: minimum jerk blended with a random monotone warp."""
    tau = np.linspace(0.0, 1.0, T)
    mj = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    w = np.exp(np.convolve(rng.normal(0.0, 0.6, T + 20), np.ones(21) / 21.0, mode="valid"))[:T]
    warp = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]))])
    warp /= warp[-1]
    a = rng.uniform(0.15, 0.4)
    return (1.0 - a) * mj + a * warp


def _smooth_noise(rng: np.random.Generator, s: np.ndarray, n: int, sigma: float) -> np.ndarray:
    """Low-frequency wobble (zero at both ends: sines of s) of size ~sigma, shape (T, n)."""
    out = np.zeros((s.shape[0], n))
    for k in range(1, 5):
        out += np.sin(k * math.pi * s)[:, None] * rng.normal(0.0, sigma / k, n)[None, :]
    return out


# --------------------------------------------------------------------------------------------------
# 2-D reaching around a hidden obstacle (paper Fig. 1 style), metres on a table plane
# --------------------------------------------------------------------------------------------------


def make_reaching(seed: int = 1001) -> dict:
    """16 episodes: 10 successful (6 pass above the box, 4 below), 6 failed (through it); 30 fps."""
    rng = np.random.default_rng(seed)
    A, B = np.array([0.10, 0.20]), np.array([0.60, 0.20])
    ang = math.radians(12.0)
    box = Box(center=[0.35, 0.205], half_extents=[0.045, 0.035],
              rotation=[[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    perp = np.array([0.0, 1.0])

    def demo(amp_range: tuple[float, float], side: float) -> np.ndarray:
        T = int(round(rng.uniform(2.0, 5.0) * 30))
        s = _timing(rng, T)
        a, b = A + rng.normal(0.0, 0.008, 2), B + rng.normal(0.0, 0.008, 2)
        gamma, p = rng.uniform(0.8, 1.25), rng.uniform(1.0, 2.0)
        amp = side * rng.uniform(*amp_range)
        X = a + s[:, None] * (b - a) + (amp * np.sin(math.pi * s**gamma) ** p)[:, None] * perp
        return X + _smooth_noise(rng, s, 2, 0.004) + rng.normal(0.0, 0.0005, (T, 2))

    episodes, labels = [], []
    plan = [True] * 6 + [True] * 4 + [False] * 6
    sides = [1.0] * 6 + [-1.0] * 4 + [0.0] * 6
    for ok, side in zip(plan, sides, strict=True):
        for _ in range(100):  # bounded rejection: successful ones clear the box, failed ones enter it
            X = demo((0.09, 0.14), side) if ok else demo((-0.025, 0.025), 1.0)
            c = box.polyline_clearance(X)
            if (ok and c > 0.01) or (not ok and c < -0.005):
                break
        else:
            raise RuntimeError("reaching: rejection sampling failed")
        episodes.append(X)
        labels.append(ok)
    order = rng.permutation(len(episodes))
    starts = [A + np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.04, 0.04)]) for _ in range(20)]
    return {
        "name": REACHING, "repo_id": "tlfsd_torch/reaching_2d_obstacle", "fps": 30,
        "episodes": [episodes[i] for i in order], "labels": [labels[i] for i in order],
        "tasks": "reach the goal without touching the hidden obstacle", "names": ["x", "y"],
        "box": box, "starts": starts, "goal": B, "seed": seed, "scale": float(np.linalg.norm(B - A)),
    }


# --------------------------------------------------------------------------------------------------
# 3-D drawer pushing (paper Fig. 4c-d style): UR5e tool position in its base frame, metres
# --------------------------------------------------------------------------------------------------


def make_pushing(seed: int = 2002) -> dict:
    """14 episodes: 8 successful (push the drawer closed, staying level), 6 failed (lift before it is closed).

    The tool starts above and behind the open drawer's front, descends onto it and pushes it
    ``L = 0.20 m`` along the drawer axis ``u``. The state is ``tool.x, tool.y, tool.z`` (m) and
    ``drawer.opening`` (m, ``L`` = open, 0 = closed; the drawer moves only when pushed). The hidden
    region is the space above the last part of the push, where a lifting tool leaves the drawer
    open.
    """
    rng = np.random.default_rng(seed)
    L, z_c = 0.20, 0.06  # push length, tool height in contact with the drawer front (m)
    u = np.array([-0.22, 0.11, 0.0])
    u /= np.linalg.norm(u)
    v = np.array([-u[1], u[0], 0.0])  # lateral, in the table plane
    e3 = np.array([0.0, 0.0, 1.0])
    front = np.array([0.52, -0.50, z_c])  # drawer front, open
    goal = front + L * u
    R = np.stack([u, v, e3], axis=1)
    box = Box(center=front + 0.80 * L * u + 0.09 * e3, half_extents=[0.25 * L, 0.05, 0.06], rotation=R)

    def demo(ok: bool) -> tuple[np.ndarray, np.ndarray]:
        T = int(round(rng.uniform(3.0, 6.0) * 20))
        s = _timing(rng, T)
        start = front - rng.uniform(0.08, 0.14) * u + rng.uniform(0.08, 0.12) * e3 + rng.normal(0.0, 0.01) * v
        # key points along the path parameter: approach (descend onto the front), push, [lift]
        s_contact = rng.uniform(0.25, 0.35)
        if ok:
            end_along, lift, s_lift = L + rng.normal(0.0, 0.004), 0.0, 1.0
        else:
            rho = rng.uniform(0.5, 0.8)
            end_along, lift, s_lift = (rho + rng.uniform(0.06, 0.1)) * L, rng.uniform(0.06, 0.10), None
        # along-u coordinate: from start to the front (approach), then the push
        a0 = float((start - front) @ u)
        q = np.clip((s - s_contact) / (1.0 - s_contact), 0.0, 1.0)
        appr = np.clip(s / s_contact, 0.0, 1.0)
        along = np.where(s < s_contact, a0 * (1.0 - appr), end_along * q)
        # height: smooth descent onto the front, level push, failed ones rise near their end
        h0 = float((start - front) @ e3)
        z = h0 * 0.5 * (1.0 + np.cos(math.pi * appr))
        if not ok:
            s_lift = s_contact + (1.0 - s_contact) * (end_along - 0.08 * L) / end_along
            r = np.clip((s - s_lift) / (1.0 - s_lift), 0.0, 1.0)
            z = z + lift * r**2 * (3.0 - 2.0 * r)
        lat0 = float((start - front) @ v)
        lat = lat0 * (1.0 - appr) + rng.normal(0.0, 0.003) * q
        X = front + along[:, None] * u + lat[:, None] * v + z[:, None] * e3
        X = X + _smooth_noise(rng, s, 3, 0.0025) + rng.normal(0.0, 0.0005, (T, 3))
        pushed = np.maximum.accumulate(np.clip((X - front) @ u, 0.0, L))
        opening = L - pushed
        return X, opening

    episodes, labels = [], []
    plan = [True] * 8 + [False] * 6
    for ok in plan:
        for _ in range(100):
            X, opening = demo(ok)
            c = box.polyline_clearance(X)
            if (ok and c > 0.01) or (not ok and c < -0.005):
                break
        else:
            raise RuntimeError("pushing: rejection sampling failed")
        episodes.append(np.concatenate([X, opening[:, None]], axis=1))
        labels.append(ok)
    order = rng.permutation(len(episodes))
    starts = [front - rng.uniform(0.08, 0.14) * u + rng.uniform(0.08, 0.12) * e3 + rng.normal(0.0, 0.015) * v
              for _ in range(20)]
    return {
        "name": PUSHING, "repo_id": "tlfsd_torch/pushing_3d_drawer", "fps": 20,
        "episodes": [episodes[i] for i in order], "labels": [labels[i] for i in order],
        "tasks": "push the drawer closed", "names": ["tool.x", "tool.y", "tool.z", "drawer.opening"],
        "box": box, "starts": starts, "goal": goal, "seed": seed, "scale": L, "robot_type": "ur5e",
    }


# --------------------------------------------------------------------------------------------------
# writing and checking
# --------------------------------------------------------------------------------------------------


def write(spec: dict, out: Path) -> Path:
    root = out / spec["name"]
    if root.exists():
        shutil.rmtree(root)
    export_dataset(root, spec["repo_id"], spec["episodes"], spec["labels"], fps=spec["fps"], tasks=spec["tasks"],
                   names=spec["names"], robot_type=spec.get("robot_type"))
    box = spec["box"]
    side = {
        "what": "hidden obstacle and test constraints of this generated dataset (tlfsd_torch data/generate.py)",
        "generator_seed": spec["seed"],
        "position_columns": spec["names"][: len(spec["goal"])],
        "obstacle_box": {"center": box.center.tolist(), "half_extents": box.half_extents.tolist(),
                         "rotation": box.rotation.tolist()},
        "novel_starts": [np.asarray(s).tolist() for s in spec["starts"]],
        "goal": np.asarray(spec["goal"]).tolist(),
        "scale_m": spec["scale"],
    }
    (root / "tlfsd_task.json").write_text(json.dumps(side, indent=1) + "\n")
    return root


def task_of(root: Path) -> Task:
    """The dataset's hidden obstacle and test constraints as a :class:`tlfsd_torch.tasks.Task` (no demos)."""
    side = json.loads((root / "tlfsd_task.json").read_text())
    b = side["obstacle_box"]
    box = Box(np.array(b["center"]), np.array(b["half_extents"]), np.array(b["rotation"]))
    return Task("hazard", [], [], {0: np.array(side["novel_starts"][0]), -1: np.array(side["goal"])}, box,
                side["scale_m"])


def check(root: Path, columns: list[str] | None) -> dict:
    """Open with LeRobotDataset and the loader, fit TLFSD, reproduce from the novel starts, count clear ones."""
    import torch

    from tlfsd_torch import TLFSD
    from tlfsd_torch.datasets import load_labelled_episodes, open_dataset

    ds = open_dataset(root)
    eps = load_labelled_episodes(root, columns=columns)
    side = json.loads((root / "tlfsd_task.json").read_text())
    task = task_of(root)
    starts = torch.tensor(side["novel_starts"], dtype=torch.float64)
    goal = torch.tensor(side["goal"], dtype=torch.float64)
    res = {"episodes": ds.meta.total_episodes, "frames": ds.meta.total_frames,
           "successful": len(eps.successful), "failed": len(eps.failed),
           "lengths": [int(X.shape[0]) for _, X, _ in eps.episodes()]}
    variants = [("successful only", eps.successful, []), ("TLFSD (both sets)", eps.successful, eps.failed),
                ("TLFSD (1 successful + failed)", eps.successful[:1], eps.failed)]
    for name, succ, fail in variants:
        model = TLFSD(n_points=100).fit(succ, fail)
        for cname, cons in (("start+goal", {0: starts, -1: goal}), ("start only", {0: starts})):
            X = model.reproduce(cons)
            clear = [task.is_clear(x.numpy()) for x in X]
            res[f"{name}, {cname}"] = {"clear": int(sum(clear)), "of": len(clear),
                                       "min_clearance_m": round(float(min(task.clearance(x.numpy()) for x in X)), 4)}
    return res


def versions() -> dict[str, str]:
    """Versions that decide the bytes written (parquet writer, lerobot's metadata layout).

    With the same versions the files are identical bit for bit; with others (e.g. lerobot 0.4.4)
    the data and metadata are the same but key order and parquet metadata differ.
    """
    from importlib.metadata import version

    # by distribution name: importing "datasets" here would look like this folder to linters
    return {name: version(name) for name in ("lerobot", "datasets", "pyarrow", "numpy")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(HERE), help="folder to write the datasets into (default: data/)")
    ap.add_argument("--check", action="store_true", help="also load each dataset, fit TLFSD and report")
    args = ap.parse_args(argv)
    if os.environ.get("PYTHONHASHSEED") != "0":
        print("note: PYTHONHASHSEED is not 0: meta/stats.json may list the same numbers in another key order",
              file=sys.stderr)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local dataset never needs the hub
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "GENERATED_WITH.json").write_text(json.dumps(versions(), indent=1) + "\n")
    for spec, cols in ((make_reaching(), None), (make_pushing(), ["tool.x", "tool.y", "tool.z"])):
        root = write(spec, out)
        print(f"wrote {root}")
        if args.check:
            print(json.dumps(check(root, cols)))
    return 0


if __name__ == "__main__":
    if os.environ.get("PYTHONHASHSEED") != "0":
        # lerobot aggregates stats over a *set* of feature names, so the key order of meta/stats.json
        # follows Python's string hashing: fix the seed (re-exec), or two runs order the same numbers differently
        os.environ["PYTHONHASHSEED"] = "0"
        os.execv(sys.executable, [sys.executable, str(Path(__file__).resolve()), *sys.argv[1:]])
    sys.exit(main())
