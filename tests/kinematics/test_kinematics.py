"""UR5e kinematics: FK against an independent DH computation, frames, Jacobian, trajectory IK, timing."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

pytest.importorskip("pytorch_kinematics")

from tlfsd_torch.errors import DimensionMismatchError, InputError, NonFiniteInputError  # noqa: E402
from tlfsd_torch.kinematics import (  # noqa: E402
    DiscontinuityError,
    IKStatus,
    JointLimitError,
    UnreachableError,
    UR5e,
    VelocityLimitError,
    rotation_angle,
    time_parameterize,
    tool_down,
    urdf_text,
)
from tlfsd_torch.paper.data import find_data_dir, load_paper_data  # noqa: E402

# Universal Robots' published UR5e DH table, typed in again here so that the check is independent
# of the package's constants and URDF.
D = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
A = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
ALPHA = [math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0]
RZ_PI = np.diag([-1.0, -1.0, 1.0, 1.0])  # base_link -> base (UR controller frame)


def dh_fk_numpy(q: np.ndarray) -> np.ndarray:
    """Standard DH: T = prod_i Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i); (N, 6) -> (N, 4, 4) in DH frame 0."""
    out = []
    for qi in np.atleast_2d(q):
        T = np.eye(4)
        for th, d, a, al in zip(qi, D, A, ALPHA, strict=True):
            ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
            T = T @ np.array(
                [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]]
            )
        out.append(T)
    return np.stack(out)


def rot_err_numpy(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    M = np.swapaxes(R1, -1, -2) @ R2
    s = 0.5 * np.linalg.norm(
        np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], -1), axis=-1
    )
    return np.arctan2(s, 0.5 * (np.trace(M, axis1=-2, axis2=-1) - 1))


@pytest.fixture(scope="module")
def robot():
    return UR5e(base_frame="base")


@pytest.fixture(scope="module")
def robot_bl():
    return UR5e()  # base_link


def rand_q(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 6, generator=g, dtype=torch.float64) * 2 - 1) * 2 * math.pi


# ---------------------------------------------------------------- model and frames
def test_urdf_is_package_data_with_ur_limits():
    import xml.etree.ElementTree as ET

    joints = {j.get("name"): j for j in ET.fromstring(urdf_text()).iter("joint")}
    rev = [j for j in joints.values() if j.get("type") == "revolute"]
    assert len(rev) == 6
    for j in rev:
        lim = j.find("limit")
        assert float(lim.get("lower")) == pytest.approx(-2 * math.pi) and float(lim.get("upper")) == pytest.approx(
            2 * math.pi
        )
        assert float(lim.get("velocity")) == pytest.approx(math.pi)  # 180 deg/s


def test_fk_matches_independent_dh(robot):
    q = rand_q(500)
    T = robot.fk(q).numpy()
    Tdh = dh_fk_numpy(q.numpy())
    pos = np.linalg.norm(T[:, :3, 3] - Tdh[:, :3, 3], axis=-1).max()
    rot = rot_err_numpy(T[:, :3, :3], Tdh[:, :3, :3]).max()
    print(f"FK vs DH: max position error {pos:.2e} m, max rotation error {rot:.2e} rad")
    # the issue asks 1e-6; float64 offsets rebuilt from the URDF give ~1e-15
    assert pos < 1e-12 and rot < 1e-12


def test_frame_conventions(robot, robot_bl):
    q = rand_q(50, seed=1)
    # tool0 is DH frame 6 exactly; base_link is DH frame 0 rotated by pi about z
    np.testing.assert_allclose(robot_bl.fk(q).numpy(), RZ_PI @ dh_fk_numpy(q.numpy()), atol=1e-12)
    # zero configuration, by hand from the table: x = a2 + a3, y = -(d4 + d6), z = d1 - d5; tool z along -y0
    T0 = robot.fk(torch.zeros(6, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(T0[:3, 3], [-0.425 - 0.3922, -(0.1333 + 0.0996), 0.1625 - 0.0997], atol=1e-12)
    np.testing.assert_allclose(T0[:3, 2], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(
        robot_bl.fk(torch.zeros(6, dtype=torch.float64)).numpy()[:3, 3], [0.8172, 0.2329, 0.0628], atol=1e-12
    )


def test_tool_offset_and_shapes():
    off = np.eye(4)
    off[:3, :3] = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    off[:3, 3] = [0.01, -0.02, 0.15]
    r = UR5e(tool_offset=off, base_frame="base")
    q = rand_q(7, seed=2)
    np.testing.assert_allclose(r.fk(q).numpy(), dh_fk_numpy(q.numpy()) @ off, atol=1e-12)
    assert r.fk(q.reshape(7, 1, 6)).shape == (7, 1, 4, 4) and r.fk_position(q[0]).shape == (3,)
    r2 = UR5e(tool_offset=[0.0, 0.0, 0.1], base_frame="base")
    np.testing.assert_allclose(r2.fk_position(q).numpy(), (dh_fk_numpy(q.numpy()) @ [0, 0, 0.1, 1])[:, :3], atol=1e-12)
    # trajectory IK refers to the tool point too
    X = torch.tensor([[0.4, -0.4, 0.3], [0.3, -0.5, 0.2]], dtype=torch.float64)
    res = r.trajectory_ik(X)
    Tq = dh_fk_numpy(res.joints.numpy()) @ off
    np.testing.assert_allclose(Tq[:, :3, 3], X.numpy(), atol=1e-12)
    np.testing.assert_allclose(Tq[:, :3, :3], tool_down().expand(2, 3, 3).numpy(), atol=1e-12)
    with pytest.raises(InputError):
        UR5e(tool_offset=np.diag([2.0, 1, 1, 1]))
    with pytest.raises(DimensionMismatchError):
        r.fk(torch.zeros(5))
    with pytest.raises(NonFiniteInputError):
        r.fk(torch.full((6,), float("nan")))


@pytest.mark.parametrize("tool", [None, [0.03, -0.01, 0.12]])
def test_jacobian_and_gradient_vs_finite_differences(tool):
    r = UR5e(tool_offset=tool)
    q = rand_q(20, seed=3)
    J = r.jacobian(q)
    h = 1e-6
    Jfd = torch.zeros_like(J)
    T = r.fk(q)
    for j in range(6):
        dq = torch.zeros(6, dtype=torch.float64)
        dq[j] = h
        Tp, Tm = r.fk(q + dq), r.fk(q - dq)
        Jfd[:, :3, j] = (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * h)
        W = (Tp[:, :3, :3] - Tm[:, :3, :3]) / (2 * h) @ T[:, :3, :3].transpose(-1, -2)  # skew(omega)
        Jfd[:, 3:, j] = torch.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], -1)
    err = (J - Jfd).abs().max().item()
    print(f"Jacobian vs central differences: {err:.1e}")
    assert err < 1e-8
    # autograd through FK: d(sum_i w . p_i)/dq = J_v^T w
    w = torch.tensor([0.3, -1.0, 0.7], dtype=torch.float64)
    qg = q.clone().requires_grad_(True)
    (r.fk_position(qg) @ w).sum().backward()
    np.testing.assert_allclose(qg.grad.numpy(), (J[:, :3].transpose(-1, -2) @ w).numpy(), atol=1e-12)


def test_closed_form_solutions_contain_the_configuration(robot):
    q = rand_q(300, seed=4)
    sols, valid = robot.ik_solutions(robot.fk(q))
    assert bool(valid.any(-1).all())
    # every valid branch reaches the pose (checked with the independent DH FK) ...
    Ts = dh_fk_numpy(sols.reshape(-1, 6).numpy()).reshape(300, 8, 4, 4)
    T = dh_fk_numpy(q.numpy())[:, None]
    pos = np.where(valid.numpy(), np.linalg.norm(Ts[..., :3, 3] - T[..., :3, 3], axis=-1), 0)
    assert pos.max() < 1e-10
    # ... and one of them is the original configuration modulo 2 pi
    d = torch.remainder(sols - q[:, None] + math.pi, 2 * math.pi) - math.pi
    assert d.abs().amax(-1).amin(-1).max() < 1e-8


# ---------------------------------------------------------------- trajectory IK
def _reproductions(name: str, n_points: int) -> torch.Tensor:
    from tlfsd_torch import TLFSD

    d = load_paper_data(name)
    demos = np.concatenate([d.successful, d.failed])
    # reaching: the paper's goal is the mean end of all demos; pushing: the closed drawer (successful ends)
    goal = demos[:, -1].mean(0) if name == "reaching_3d" else d.successful[:, -1].mean(0)
    model = TLFSD(n_points=n_points).fit(successful=d.successful, failed=d.failed)
    return model.reproduce({0: torch.as_tensor(demos[:, 0]), -1: torch.as_tensor(goal)})


@pytest.mark.skipif(find_data_dir() is None, reason="../shared/data is absent: paper UR5e reproductions not checked")
@pytest.mark.parametrize("name", ["reaching_3d", "pushing_3d"])
def test_trajectory_ik_on_paper_reproductions(name, robot):
    # 200 points: at the paper's 50 the reproductions from the failed starts jump 4-7 cm in their first
    # segment (a property of the Cartesian reproduction), i.e. up to 0.18 rad in the elbow
    X = _reproductions(name, 200)  # (4, 200, 3), metres, assumed in UR's base frame
    res = robot.trajectory_ik(X)
    assert res.success
    q = res.joints.numpy()
    # independent check of the joints with the numpy DH FK
    Tq = dh_fk_numpy(q.reshape(-1, 6)).reshape(*q.shape[:2], 4, 4)
    pos = np.linalg.norm(Tq[..., :3, 3] - X.numpy(), axis=-1).max()
    rot = rot_err_numpy(Tq[..., :3, :3], tool_down().numpy()).max()
    step = np.abs(np.diff(q, axis=1)).max()
    print(f"{name}: max position error {pos:.1e} m, orientation {rot:.1e} rad, max joint step {step:.3f} rad")
    assert pos < 1e-4 and rot < 1e-3  # 0.1 mm, 1 mrad (measured ~1e-15)
    assert step < 0.1
    assert np.abs(q).max() <= 2 * math.pi
    assert float(res.position_error.max()) < 1e-9 and float(res.orientation_error.max()) < 1e-9


def test_out_of_reach_target_is_reported(robot):
    X = torch.tensor([[0.4, -0.4, 0.3], [0.45, -0.4, 0.3], [2.0, 0.0, 0.3], [0.5, -0.4, 0.3]], dtype=torch.float64)
    res = robot.trajectory_ik(X, on_failure="report")
    assert res.status.tolist() == [IKStatus.OK, IKStatus.OK, IKStatus.UNREACHABLE, IKStatus.OK]
    assert not res.reachable[2] and torch.isnan(res.joints[2]).all() and torch.isfinite(res.joints[[0, 1, 3]]).all()
    assert torch.isnan(res.position_error[2]) and not res.success
    with pytest.raises(UnreachableError, match="point 2") as ei:
        robot.trajectory_ik(X)
    assert isinstance(ei.value, ValueError) and ei.value.result is not None
    # a point on the base axis (closer than d4 to it) is unreachable with the tool down, too
    assert (
        robot.trajectory_ik(torch.tensor([[0.0, 0.05, 0.4]]), on_failure="report").status.item() == IKStatus.UNREACHABLE
    )


def test_continuous_beyond_pi_and_joint_limits(robot):
    # a circle around the base: the base joint must turn continuously past +-pi (no 2 pi wrap) ...
    # (the tool yaw turns with the base, so that only the base joint winds up)
    def circle(turns, n):
        a = torch.linspace(0, 2 * math.pi * turns, n, dtype=torch.float64)
        X = torch.stack([0.5 * torch.cos(a), 0.5 * torch.sin(a), 0.2 + 0 * a], -1)
        return X, torch.stack([tool_down(float(ai)) for ai in a])

    res = robot.trajectory_ik(*circle(1.25, 200), max_joint_step=0.1)
    q1 = res.joints[:, 0]
    assert float(q1.max() - q1.min()) == pytest.approx(1.25 * 2 * math.pi, abs=1e-6)
    assert float(res.max_step) < 0.05 and float(res.joints[:, 5].std()) < 1e-6
    # ... and a path needing more than the +-2 pi range is refused, not wrapped
    r = robot.trajectory_ik(*circle(2.5, 400), on_failure="report")
    lim = r.status == IKStatus.JOINT_LIMIT
    assert lim.any() and not r.within_limits.all() and r.ok.any()
    assert torch.isnan(r.joints[lim]).all()
    with pytest.raises(JointLimitError, match="shoulder_pan_joint"):
        robot.trajectory_ik(*circle(2.5, 400))
    with pytest.raises(JointLimitError):
        robot.trajectory_ik(*circle(0.1, 5), seed=[7.0, 0, 0, 0, 0, 0])
    # narrower limits (ur_description's elbow +-pi): a solution with the elbow beyond them is refused
    lim = torch.full((6,), 2 * math.pi, dtype=torch.float64)
    lim[2] = 0.5
    narrow = UR5e(base_frame="base", joint_limits=(-lim, lim))
    r = narrow.trajectory_ik(torch.tensor([[0.4, -0.4, 0.3]]), on_failure="report")
    assert robot.trajectory_ik(torch.tensor([[0.4, -0.4, 0.3]])).joints[0, 2].abs() > 0.5
    assert r.status.item() == IKStatus.JOINT_LIMIT


def test_discontinuity_is_reported(robot):
    X = torch.tensor([[0.5, -0.3, 0.3], [-0.3, 0.5, 0.3]], dtype=torch.float64)  # 1.1 m apart, no point between
    res = robot.trajectory_ik(X, max_joint_step=0.1, on_failure="report")
    assert res.status.tolist() == [IKStatus.OK, IKStatus.DISCONTINUOUS]
    with pytest.raises(DiscontinuityError):
        robot.trajectory_ik(X, max_joint_step=0.1)
    assert robot.trajectory_ik(X, max_joint_step=None).success


def test_per_point_orientation_recovers_joint_path(robot_bl):
    t = torch.linspace(0, 1, 60, dtype=torch.float64)[:, None]
    q0 = torch.tensor([0.3, -1.2, 1.5, -1.9, -1.4, 0.4], dtype=torch.float64)
    q = q0 + t * torch.tensor([1.2, 0.3, -0.6, 0.8, 0.9, -2.0], dtype=torch.float64)
    T = robot_bl.fk(q)
    res = robot_bl.trajectory_ik(T[:, :3, 3], T[:, :3, :3], seed=q0)
    assert (res.joints - q).abs().max() < 1e-9


def test_batch_equals_loop(robot):
    g = torch.Generator().manual_seed(5)
    t = torch.linspace(0, 1, 40, dtype=torch.float64)[None, :, None]
    a = torch.rand(3, 1, 3, generator=g, dtype=torch.float64) * torch.tensor([0.6, 0.3, 0.3]) + torch.tensor(
        [-0.3, -0.6, 0.1]
    )
    b = torch.rand(3, 1, 3, generator=g, dtype=torch.float64) * torch.tensor([0.6, 0.3, 0.3]) + torch.tensor(
        [-0.3, -0.6, 0.1]
    )
    X = a + t * (b - a)
    seeds = robot.trajectory_ik(X).seed.clone()
    batch = robot.trajectory_ik(X, seed=seeds)
    for i in range(3):
        one = robot.trajectory_ik(X[i], seed=seeds[i])
        assert torch.equal(one.joints, batch.joints[i]) and torch.equal(one.status, batch.status[i])
    default = robot.trajectory_ik(X)
    for i in range(3):
        assert torch.allclose(robot.trajectory_ik(X[i]).joints, default.joints[i], atol=0, rtol=0)


def test_bad_ik_inputs(robot):
    X = torch.tensor([[0.4, -0.4, 0.3]], dtype=torch.float64)
    with pytest.raises(DimensionMismatchError):
        robot.trajectory_ik(torch.zeros(5, 2))
    with pytest.raises(NonFiniteInputError):
        robot.trajectory_ik(torch.tensor([[0.4, float("nan"), 0.3]]))
    with pytest.raises(InputError):
        robot.trajectory_ik(X, orientation=torch.eye(3) * 2)
    with pytest.raises(DimensionMismatchError):
        robot.trajectory_ik(X, orientation=torch.eye(3).expand(4, 3, 3))
    with pytest.raises(InputError):
        robot.trajectory_ik(X, on_failure="ignore")
    with pytest.raises(DimensionMismatchError):
        robot.trajectory_ik(X, seed=[0.0] * 5)


def test_damped_least_squares_refinement(robot):
    # the closed form is exact, so exercise the fallback directly: perturbed joints are pulled back
    q = rand_q(10, seed=6).clamp(-3, 3)
    poses = robot.fk(q).unsqueeze(0)
    noisy = (q + 1e-3 * torch.randn(10, 6, generator=torch.Generator().manual_seed(7), dtype=torch.float64)).unsqueeze(
        0
    )
    pe, re, _ = robot.verify_solutions(noisy, poses, torch.ones(1, 10, dtype=torch.bool), position_tol=1e-12,
                                       orientation_tol=1e-12)
    assert float(pe.max()) < 1e-10 and float(re.max()) < 1e-10
    pe2, re2, _ = robot.verify_solutions(noisy, poses, position_tol=1e-12, orientation_tol=1e-12)  # all reachable
    assert torch.equal(pe, pe2) and torch.equal(re, re2)


def test_float32_robot():
    r = UR5e(base_frame="base", dtype=torch.float32)
    q = rand_q(20, seed=8)
    T = r.fk(q.float())
    assert T.dtype == torch.float32
    assert np.abs(T.double().numpy() - dh_fk_numpy(q.numpy())).max() < 1e-5


# ---------------------------------------------------------------- timing
def _joint_path():
    t = torch.linspace(0, 1, 80, dtype=torch.float64)[:, None]
    return torch.tensor([0.1, -1.3, 1.4, -1.6, -1.5, 0.2]) + torch.sin(3 * t) * torch.tensor(
        [1.0, 0.4, -0.6, 0.5, 0.2, 2.5]
    )


@pytest.mark.parametrize("profile", ["min_jerk", "linear"])
def test_time_parameterization_respects_velocity_limits(profile):
    q = _joint_path()
    vmax = 0.5 * math.pi
    traj = time_parameterize(q, max_velocity=vmax, profile=profile)
    assert traj.peak_velocity_ratio == pytest.approx(1.0)
    assert bool((traj.times.diff() >= 0).all()) and traj.times[-1].item() == pytest.approx(traj.duration)
    pos, _ = traj.sample(traj.times)
    np.testing.assert_allclose(pos.numpy(), q.numpy(), atol=1e-9)  # the waypoints are passed at their times
    fine = traj.resample(2000)
    fd = fine.positions.diff(dim=0) / fine.times.diff().clamp_min(1e-12).unsqueeze(-1)
    peak = float(fd.abs().max()) / vmax
    print(f"{profile}: duration {traj.duration:.3f} s, peak finite-difference speed {peak:.4f} x limit")
    assert peak <= 1.0 + 1e-6 and peak > 0.9  # at the limit, not over it, and not needlessly slow
    assert float(fine.velocities.abs().max()) <= vmax * (1 + 1e-9)
    if profile == "min_jerk":
        assert float(traj.velocities[0].abs().max()) == 0.0 and float(traj.velocities[-1].abs().max()) == 0.0
    with pytest.raises(VelocityLimitError):
        time_parameterize(q, duration=0.9 * traj.duration, max_velocity=vmax, profile=profile)
    slow = time_parameterize(q, duration=2 * traj.duration, max_velocity=vmax, profile=profile)
    assert slow.peak_velocity_ratio == pytest.approx(0.5)


def test_lerobot_frames_and_bad_timing_inputs():
    q = _joint_path()
    traj = time_parameterize(q, duration=12.0)
    fr = traj.to_lerobot_frames(fps=30)
    n = int(math.ceil(12.0 * 30)) + 1
    assert fr["observation.state"].shape == (n, 6) and fr["action"].shape == (n, 6) and fr["timestamp"].shape == (n,)
    assert fr["action"].dtype == torch.float32
    np.testing.assert_allclose(fr["action"][:-1].numpy(), fr["observation.state"][1:].numpy())
    np.testing.assert_allclose(fr["timestamp"].diff().numpy(), 1 / 30, atol=1e-6)  # float32 seconds
    np.testing.assert_allclose(fr["observation.state"][-1].numpy(), q[-1].numpy(), atol=1e-6)
    bad = q.clone()
    bad[5, 2] = float("nan")
    with pytest.raises(NonFiniteInputError):
        time_parameterize(bad)
    with pytest.raises(DimensionMismatchError):
        time_parameterize(q[:, :5])
    with pytest.raises(InputError):
        time_parameterize(q, profile="cubic")


def test_rotation_angle_is_accurate_near_zero():
    a = 1e-9
    R = torch.tensor([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]], dtype=torch.float64)
    assert rotation_angle(R).item() == pytest.approx(a, rel=1e-6)
