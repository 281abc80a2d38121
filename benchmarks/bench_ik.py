"""UR5e kinematics benchmark: trajectory IK latency (target: a 200-point path in under 100 ms), FK, Jacobian.

Prints a table and writes ``benchmarks/results/ik.json``. Each case is the median of repeated runs after
a warm-up, on one CPU thread by default (the machines are shared). Also measures the float32 error of
pytorch-kinematics' own URDF parse that ``UR5e`` avoids by rebuilding the offsets in float64.

    python benchmarks/bench_ik.py [--repeats 20] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _timing import timeit  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from tlfsd_torch.kinematics import UR5E_DH, UR5e, dh_transform, time_parameterize, urdf_text  # noqa: E402
from tlfsd_torch.paper.data import find_data_dir, load_paper_data  # noqa: E402

BUDGET_MS = 100.0  # the bound for a 200-point path


def synthetic_path(T: int, B: int | None = None, seed: int = 0) -> torch.Tensor:
    """Smooth tool paths in front of the arm (metres, UR base frame), like the paper's table-top demos."""
    g = torch.Generator().manual_seed(seed)
    n = 1 if B is None else B
    s = torch.linspace(0, 1, T, dtype=torch.float64)[None, :, None]
    a = torch.tensor([-0.4, -0.45, 0.5]) + 0.05 * torch.randn(n, 1, 3, generator=g, dtype=torch.float64)
    b = torch.tensor([0.4, -0.45, 0.05]) + 0.05 * torch.randn(n, 1, 3, generator=g, dtype=torch.float64)
    bump = torch.sin(math.pi * s) * torch.tensor([0.0, -0.15, 0.1], dtype=torch.float64)
    X = a + s * (b - a) + bump
    return X[0] if B is None else X


def paper_path(T: int) -> tuple[torch.Tensor, str] | None:
    """A TLFSD reproduction of pushing_3d at T points, if ../shared/data is there."""
    if find_data_dir() is None:
        return None
    from tlfsd_torch import TLFSD

    d = load_paper_data("pushing_3d")
    model = TLFSD(n_points=T).fit(successful=d.successful, failed=d.failed)
    X = model.reproduce({0: torch.as_tensor(d.successful[0, 0]), -1: torch.as_tensor(d.successful[:, -1].mean(0))})
    return X, "pushing_3d reproduction"


def pk_float32_error() -> float:
    """Position error (m) of pytorch-kinematics' plain URDF parse (float32 origins, then .to(float64))."""
    import pytorch_kinematics as pk

    chain = pk.build_serial_chain_from_urdf(urdf_text(), "tool0", "base").to(dtype=torch.float64)
    q = (torch.rand(2000, 6, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 2 - 1) * math.pi
    T = chain.forward_kinematics(q).get_matrix()
    Tdh = torch.eye(4, dtype=torch.float64).expand(2000, 4, 4)
    for i in range(6):
        Tdh = Tdh @ dh_transform(q[:, i], UR5E_DH["d"][i], UR5E_DH["a"][i], UR5E_DH["alpha"][i])
    return float((T[:, :3, 3] - Tdh[:, :3, 3]).norm(dim=-1).max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    robot = UR5e(base_frame="base")
    rows = []

    def case(name: str, fn, items: int, unit: str) -> float:
        ms = timeit(fn, args.repeats)
        rows.append({"case": name, "ms": ms, "items": items, "us_per_item": 1e3 * ms / items, "unit": unit})
        return ms

    X200 = synthetic_path(200)
    res = robot.trajectory_ik(X200)
    ms200 = case("trajectory_ik, 1 path x 200 points (synthetic)", lambda: robot.trajectory_ik(X200), 200, "point")
    checks = {
        "ik_200_ms": ms200,
        "ik_200_under_budget": ms200 < BUDGET_MS,
        "ik_200_max_position_error_m": float(res.position_error.max()),
        "ik_200_max_orientation_error_rad": float(res.orientation_error.max()),
        "ik_200_max_joint_step_rad": float(res.max_step),
    }
    pp = paper_path(200)
    if pp is not None:
        Xp, label = pp
        rp = robot.trajectory_ik(Xp)
        msp = case(f"trajectory_ik, 1 path x 200 points ({label})", lambda: robot.trajectory_ik(Xp), 200, "point")
        checks.update(
            {
                "ik_200_paper_ms": msp,
                "ik_200_paper_max_position_error_m": float(rp.position_error.max()),
                "ik_200_paper_max_joint_step_rad": float(rp.max_step),
            }
        )
    X16 = synthetic_path(200, B=16)
    case("trajectory_ik, 16 paths x 200 points (batched)", lambda: robot.trajectory_ik(X16), 16 * 200, "point")
    X1000 = synthetic_path(1000)
    case("trajectory_ik, 1 path x 1000 points", lambda: robot.trajectory_ik(X1000), 1000, "point")
    q = (torch.rand(10000, 6, generator=torch.Generator().manual_seed(2), dtype=torch.float64) * 2 - 1) * math.pi
    poses = robot.fk(q)
    case("ik_solutions (8 closed-form branches), 10000 poses", lambda: robot.ik_solutions(poses), 10000, "pose")
    case("fk, 10000 configurations", lambda: robot.fk(q), 10000, "config")
    case("jacobian, 10000 configurations", lambda: robot.jacobian(q), 10000, "config")
    case("time_parameterize, 200 waypoints", lambda: time_parameterize(res.joints), 200, "waypoint")
    checks["pk_float32_parse_position_error_m"] = pk_float32_error()
    Tdh = torch.eye(4, dtype=torch.float64).expand(q.shape[0], 4, 4)
    for i in range(6):
        Tdh = Tdh @ dh_transform(q[:, i], UR5E_DH["d"][i], UR5E_DH["a"][i], UR5E_DH["alpha"][i])
    checks["ur5e_float64_position_error_m"] = float((poses[:, :3, 3] - Tdh[:, :3, 3]).norm(dim=-1).max())

    print(f"{'case':58s} {'ms':>9s} {'us/item':>9s}")
    for r in rows:
        print(f"{r['case']:58s} {r['ms']:9.2f} {r['us_per_item']:9.2f}")
    print()
    for k, v in checks.items():
        print(f"{k:44s} {v:.3g}" if isinstance(v, float) else f"{k:44s} {v}")
    verdict = "PASS" if ms200 < BUDGET_MS else "FAIL"
    print(f"\n200-point trajectory IK: {ms200:.1f} ms (budget {BUDGET_MS:.0f} ms): {verdict}")
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "threads": args.threads,
        "repeats": args.repeats,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "numpy": np.__version__,
    }
    (out / "ik.json").write_text(json.dumps({"rows": rows, "checks": checks, "meta": meta}, indent=2))
    print(f"wrote {out / 'ik.json'}")


if __name__ == "__main__":
    main()
