"""Paper Fig. 4 on the UR5e: TLFSD reproductions of reaching_3d / pushing_3d mapped to joint trajectories.

For each set, TLFSD is fitted on the successful and failed demos and reproduces one trajectory from
each demo's start (reaching: to the mean end of all demos, the paper's constraint; pushing: to the
mean end of the successful demos, the closed drawer). Each reproduction goes through the UR5e's
trajectory IK (tool pointing down), is timed within the UR5e's joint speed limits, and the FK of
the joints is overlaid on the Cartesian result. Writes ``out/ur5e_3d.png`` (3D scene with the box /
drawer) and ``out/ur5e_3d_joints.png`` (joint angles against time), and prints a table.

Frame: the data holds tool positions "as recorded on the arm" without naming the frame. We assume UR's
controller ``base`` frame (the DH frame 0, in which the teach pendant and RTDE report the TCP), and
``tool0`` as the recorded point (no TCP offset). The arm's reach cannot tell ``base`` from
``base_link``: they differ by a rotation of pi about the base axis, about which the workspace is
symmetric (all points lie 0.46-0.66 m from the base axis and at most 0.73 m from the shoulder, inside
the UR5e's 0.85 m reach and outside the d4 = 0.133 m cylinder around the axis); with ``--frame
base_link`` the joints are identical except the base joint, shifted by pi (the script checks this).

    python examples/ur5e_3d.py [--n-points 200] [--frame base] [--speed 0.5] [--out out]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.kinematics import UR5E_DH, UR5e, time_parameterize  # noqa: E402
from tlfsd_torch.paper.data import find_data_dir, load_paper_data  # noqa: E402

SETS = ("reaching_3d", "pushing_3d")


def reproduce(name: str, n_points: int):
    """Fit TLFSD on a set and reproduce from every demo's start; returns data, demos, labels, X (B, T, 3)."""
    d = load_paper_data(name)
    demos = np.concatenate([d.successful, d.failed])
    labels = ["successful"] * len(d.successful) + ["failed"] * len(d.failed)
    goal = demos[:, -1].mean(0) if name == "reaching_3d" else d.successful[:, -1].mean(0)
    model = TLFSD(n_points=n_points).fit(successful=d.successful, failed=d.failed)
    X = model.reproduce({0: torch.as_tensor(demos[:, 0]), -1: torch.as_tensor(goal)})
    return d, demos, labels, X


def box_faces(x, y, z):
    c = np.array([[x[i], y[j], z[k]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    idx = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    return [c[i] for i in idx]


def drawer_faces(corners):
    c = np.asarray(corners, dtype=float)  # the paper's order: front face 0-3, back face 4-7
    idx = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    return [c[i] for i in idx]


def arm_points(robot: UR5e, q: torch.Tensor) -> np.ndarray:
    """Origins of the chain's frames (base ... tool0), for a stick drawing of the arm."""
    frames = robot.chain.forward_kinematics(q.reshape(1, 6), end_only=False)
    pts = [frames[n].get_matrix()[0, :3, 3].numpy() for n in robot.chain.get_frame_names(exclude_fixed=False)]
    return np.array(pts)


def draw_scene(ax, name: str, meta: dict) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    scene = meta.get("scene", {})
    if "box" in scene:
        b = scene["box"]
        ax.add_collection3d(
            Poly3DCollection(
                box_faces(b["x"], b["y"], b["z"]), facecolor="tab:red", alpha=0.25, edgecolor="darkred", lw=0.6
            )
        )
    if "target_cylinder" in scene:
        c = scene["target_cylinder"]
        th, zz = np.meshgrid(np.linspace(0, 2 * np.pi, 40), np.linspace(c["z"], c["z"] + c["height"], 2))
        ax.plot_surface(
            c["x"] + c["radius"] * np.cos(th), c["y"] + c["radius"] * np.sin(th), zz, color="tab:blue", alpha=0.4, lw=0
        )
    if "drawer_corners" in scene:
        ax.add_collection3d(
            Poly3DCollection(
                drawer_faces(scene["drawer_corners"]),
                facecolor="tab:brown",
                alpha=0.25,
                edgecolor="saddlebrown",
                lw=0.6,
            )
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-points", type=int, default=200, help="reproduction resolution (the paper used 50)")
    ap.add_argument("--frame", choices=("base", "base_link"), default="base", help="frame the data is assumed in")
    ap.add_argument("--speed", type=float, default=0.5, help="fraction of the UR5e joint speed limit (180 deg/s)")
    ap.add_argument("--out", type=Path, default=ROOT / "out")
    args = ap.parse_args()
    if find_data_dir() is None:
        print("ur5e_3d: ../shared/data is absent (set TLFSD_DATA to the paper-data folder); nothing to do.")
        return 0
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robot = UR5e(base_frame=args.frame)
    other = UR5e(base_frame="base_link" if args.frame == "base" else "base")
    shoulder = np.array([0.0, 0.0, UR5E_DH["d"][0]])
    fig = plt.figure(figsize=(15, 7))
    figj, axj = plt.subplots(2, 6, figsize=(17, 6.5), sharex="row")
    header = (
        f"{'set':12s} {'start of':11s} {'pts':>4s} {'ok':>4s} {'pos err m':>10s} {'rot err rad':>11s} "
        f"{'max step':>9s} {'duration s':>10s} {'peak v/lim':>10s}"
    )
    print(header)
    print("-" * len(header))
    colors = plt.cm.viridis(np.linspace(0.0, 0.85, 4))
    for si, name in enumerate(SETS):
        d, demos, labels, X = reproduce(name, args.n_points)
        pts = demos.reshape(-1, 3)
        rad, reach = np.hypot(pts[:, 0], pts[:, 1]), np.linalg.norm(pts - shoulder, axis=1)
        res = robot.trajectory_ik(X, on_failure="report")
        alt = other.trajectory_ik(X, on_failure="report")
        dq = (alt.joints - res.joints).abs().amax(dim=(0, 1))
        same = bool(dq[1:].max() < 1e-9) and abs(float(dq[0]) - math.pi) < 1e-9
        Xfk = robot.fk_position(torch.nan_to_num(res.joints)).numpy()
        ax = fig.add_subplot(1, 2, si + 1, projection="3d")
        for k, demo in enumerate(demos):
            ax.plot(
                *demo.T,
                color="tab:green" if labels[k] == "successful" else "tab:red",
                lw=1.5,
                alpha=0.5,
                label=f"{labels[k]} demos" if labels.index(labels[k]) == k else None,
            )
        for b in range(X.shape[0]):
            ok = res.ok[b]
            traj = time_parameterize(res.joints[b], max_velocity=args.speed * math.pi) if bool(ok.all()) else None
            ax.plot(*X[b].numpy().T, color="k", lw=3, alpha=0.8, label="TLFSD reproductions" if b == 0 else None)
            every = max(1, X.shape[1] // 25)  # markers on every few points, so that the line stays visible
            ax.plot(
                *Xfk[b][ok.numpy()][::every].T,
                ls="none",
                marker="o",
                ms=4,
                mfc="none",
                mec="darkorange",
                mew=1.2,
                label="FK of the IK joints" if b == 0 else None,
            )
            print(
                f"{name:12s} {labels[b] + ' ' + str(b):11s} {X.shape[1]:4d} {int(ok.sum()):4d} "
                f"{float(res.position_error[b].max()):10.1e} {float(res.orientation_error[b].max()):11.1e} "
                f"{float(res.max_step[b]):9.3f} {traj.duration if traj else float('nan'):10.2f} "
                f"{traj.peak_velocity_ratio * args.speed if traj else float('nan'):10.2f}"
            )
            if traj is not None:
                for j in range(6):
                    axj[si, j].plot(
                        traj.times.numpy(),
                        np.degrees(traj.positions[:, j].numpy()),
                        color=colors[b],
                        label=f"from {labels[b]} start {b}",
                    )
        arm = arm_points(robot, res.joints[0, 0])
        ax.plot(*arm.T, "-o", color="0.35", lw=2.5, ms=3, label="UR5e (DH skeleton) at the first start")
        ax.scatter([0], [0], [0], s=120, marker="s", color="0.2", label="UR5e base (origin)")
        draw_scene(ax, name, d.meta)
        ax.set_title(f"{name}: reproductions and FK of their UR5e joints ({args.frame} frame)", fontsize=10)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        lims = ((-0.7, 0.7), (-0.8, 0.15), (0.0, 0.65))
        ax.set_xlim(*lims[0])
        ax.set_ylim(*lims[1])
        ax.set_zlim(*lims[2])
        ax.set_box_aspect([hi - lo for lo, hi in lims])  # metric: equal scale on the three axes
        ax.view_init(elev=25, azim=-120 if name == "reaching_3d" else -60)
        ax.legend(fontsize=7, loc="upper left")
        print(
            f"{'':12s} frame check: demo points {rad.min():.2f}-{rad.max():.2f} m from the base axis "
            f"(> d4 = 0.133 m), <= {reach.max():.2f} m from the shoulder (reach 0.85 m); "
            f"other frame gives the same joints but q1 + pi: {same}"
        )
        for j, jn in enumerate(robot.joint_names):
            axj[si, j].set_title(f"{name}: {jn.replace('_joint', '')}", fontsize=9)
            axj[si, j].set_xlabel("time (s)")
            axj[si, j].grid(alpha=0.3)
        axj[si, 0].set_ylabel("joint angle (deg)")
    axj[0, 0].legend(fontsize=7)
    args.out.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(args.out / "ur5e_3d.png", dpi=110)
    figj.suptitle(f"UR5e joint trajectories (min-jerk timing at {args.speed:.0%} of 180 deg/s)", fontsize=11)
    figj.tight_layout()
    figj.savefig(args.out / "ur5e_3d_joints.png", dpi=100)
    print(f"wrote {args.out / 'ur5e_3d.png'} and {args.out / 'ur5e_3d_joints.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
