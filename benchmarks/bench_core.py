"""Core benchmark: reproduction latency, batched starts, independent problems, long T, GMM sweep.

Prints a table and writes ``benchmarks/results/core.json``. Every case is timed as the median of
repeated runs after a warm-up, with its baseline run in the same process (the machines are noisy:
compare ratios, not absolute numbers across runs).

    python benchmarks/bench_core.py [--repeats 20] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _timing import timeit  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.quadratic.solver import banded_cholesky  # noqa: E402
from tlfsd_torch.tasks import make_task  # noqa: E402


def random_spd_band(B: int, T: int, n: int, seed: int = 0) -> torch.Tensor:
    """A batch of SPD block-tridiagonal matrices like TLFSD's (precisions plus an elastic chain)."""
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(B, T, n, n, generator=g, dtype=torch.float64)
    P = A @ A.transpose(-1, -2) + 0.5 * torch.eye(n, dtype=torch.float64)
    Hb = torch.zeros(B, T, 2, n, n, dtype=torch.float64)
    lam = 10.0
    eye = torch.eye(n, dtype=torch.float64)
    Hb[:, :, 0] = P + lam * eye
    Hb[:, 1:-1, 0] += lam * eye
    Hb[:, 1:, 1] = -lam * eye
    return Hb


def scipy_banded(Hb: torch.Tensor) -> list[np.ndarray]:
    """Convert block bands to scipy's upper scalar band storage (done once, outside the timing)."""
    B, T, p1, n, _ = Hb.shape
    u = p1 * n - 1  # scalar bandwidth
    N = T * n
    Hd = None
    out = []
    from tlfsd_torch.quadratic.solver import band_to_dense

    for k in range(B):
        Hd = band_to_dense(Hb[k]).numpy()
        ab = np.zeros((u + 1, N))
        for d in range(u + 1):  # ab[u - d, j] = H[j - d, j]
            ab[u - d, d:] = np.diagonal(Hd, offset=d)
        out.append(ab)
    return out


def scipy_loop(abs_: list[np.ndarray], b: torch.Tensor) -> np.ndarray:
    """Baseline: scipy.linalg.solveh_banded (LAPACK pbsv) called once per problem."""
    from scipy.linalg import solveh_banded

    bn = b.numpy().reshape(b.shape[0], -1)
    return np.stack([solveh_banded(ab, bk) for ab, bk in zip(abs_, bn, strict=True)]).reshape(b.shape)


def naive_loop(Hb: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Baseline: a per-time-step block Cholesky (block tridiagonal) in torch."""
    T = Hb.shape[-4]
    Ls, Cs = [], []
    y = []
    prevL = None
    for t in range(T):
        D = Hb[..., t, 0, :, :]
        if t > 0:
            C = torch.linalg.solve_triangular(prevL, Hb[..., t, 1, :, :].transpose(-1, -2), upper=False)
            C = C.transpose(-1, -2)
            D = D - C @ C.transpose(-1, -2)
        else:
            C = None
        L = torch.linalg.cholesky(D)
        Ls.append(L)
        Cs.append(C)
        rhs = b[..., t, :, None] - (C @ y[-1] if t > 0 else 0)
        y.append(torch.linalg.solve_triangular(L, rhs, upper=False))
        prevL = L
    x = [None] * T
    for t in reversed(range(T)):
        r = y[t] - (Cs[t + 1].transpose(-1, -2) @ x[t + 1] if t + 1 < T else 0)
        x[t] = torch.linalg.solve_triangular(Ls[t].transpose(-1, -2), r, upper=True)
    return torch.stack([v[..., 0] for v in x], -2)




def clearance_rows_(add, R: int) -> None:
    """Rows for reproductions whose clearance is active: one start, and 1000 starts, per dimension."""
    for n in (2, 3):
        _clearance_case(add, R, n)


def _clearance_case(add, R: int, n: int) -> None:
    from tlfsd_torch.tasks.rescue import make_rescue_task
    from tlfsd_torch.tlfsd.plan import treatment_of
    from tlfsd_torch.tlfsd.solve import parse, solve

    task = make_rescue_task(np.random.default_rng(4 + n), n, seed=4 + n)
    model = TLFSD(n_points=100).fit(task.successful, task.failed)
    cons = task.constraints
    _, info = model.reproduce(cons, return_info=True)
    assert bool(info["clearance"]["solved"]) and bool(info["clearance"]["certified"]), "clearance not active"
    add(f"reproduce, rescue T=100 n={n}, clearance active", timeit(lambda: model.reproduce(cons), R), target=5.0)
    rng = np.random.default_rng(1)
    starts = cons[0] + 0.01 * task.scale * rng.standard_normal((1000, n))
    many = {0: starts, -1: cons[-1]}
    _, info = model.reproduce(many, return_info=True)
    frac = float(info["clearance"]["solved"].double().mean())
    problem = model.problem()
    sol = solve(problem, parse(problem, many))
    Hb = treatment_of(model.problem()).matrix(sol.plan.H[sol.candidate[:1], sol.grid[:1]], sol.cons)
    # baseline: one LAPACK banded factor + solve (scipy solveh_banded) per start, the least a
    # per-start loop pays for the quadratic alone (without any clearance)
    abs_ = scipy_banded(Hb) * 1000
    rhs = torch.randn(1000, 100, n, dtype=torch.float64)
    base = timeit(lambda: scipy_loop(abs_, rhs), 3, warmup=1)
    ours = timeit(lambda: model.reproduce(many), max(3, R // 4))
    add(f"1000 starts, rescue n={n}, clearance active in {frac:.0%}", ours, base, "LAPACK banded solve loop (x1000)",
        target=50.0)
    quad = TLFSD(n_points=100, failure="weight").fit(task.successful, task.failed)
    quad.reproduce(many)
    q = timeit(lambda: quad.reproduce(many), max(3, R // 4))
    add(f"  (same 1000 starts, quadratic only: goal ours <= 2x, {ours / q:.1f}x)", ours, q,
        "1000 starts, failure='weight'", target=2 * q)
    add(f"  (1000 starts, quadratic only: goal <= 1/10 of the LAPACK loop, {q / base:.2f})", q, base,
        "LAPACK banded solve loop (x1000)", target=0.1 * base)


def _lift(task, n: int):
    """A 3-D task's demos and constraints rotated into ``n`` dimensions (an orthonormal 3-frame)."""
    Q = np.linalg.qr(np.random.default_rng(0).standard_normal((n, n)))[0][:, :3]
    lift = lambda D: np.asarray(D) @ Q.T  # noqa: E731
    return ([lift(D) for D in task.successful], [lift(D) for D in task.failed],
            {k: lift(v) for k, v in task.constraints.items()})


def first_rows(add, R: int) -> None:
    """The first reproduction after a fit (every plan built then), n = 3 and n = 7, against a warm one."""
    for n, target in ((3, 50.0), (7, 150.0)):
        S, F, cons = _lift(make_task("multimodal", seed=3, n=3), n)
        models = [TLFSD(n_points=100).fit(S, F) for _ in range(max(3, R // 4))]
        first = [timeit(lambda m=m, c=cons: m.reproduce(c), 1, warmup=0) for m in models]
        warm = timeit(lambda m=models[0], c=cons: m.reproduce(c), R)
        add(f"first reproduction after fit, multimodal n={n} ({len(models[0].modes_)} modes)",
            sorted(first)[len(first) // 2], warm, "the same call, warm", target=target)


def fig1_rows(add, R: int) -> None:
    """The paper's Fig. 1 with defaults against the same model's quadratic alone (``failure="weight"``)."""
    from tlfsd_torch.paper.reaching import fig1_problem

    S, F, cons, _, T, _ = fig1_problem()
    full = TLFSD(n_points=T).fit(S, F)
    quad = TLFSD(n_points=T, failure="weight").fit(S, F)
    full.reproduce(cons)
    quad.reproduce(cons)
    q = timeit(lambda: quad.reproduce(cons), R)
    add("Fig. 1, defaults (one reproduction)", timeit(lambda: full.reproduce(cons), R), q,
        "Fig. 1, quadratic only", target=2 * q)


def per_call_rows(add, model: TLFSD, cons: dict, R: int) -> list[float]:
    """Per-call settings keep their plans: 100 calls with one, against 100 plain calls, interleaved
    pair by pair in this process; returns the ratios (the goal: at most 2)."""
    ratios = []
    for name, kw in (("failure_strength=0.5", {"failure_strength": 0.5}), ("smoothness=0.02", {"smoothness": 0.02}),
                     ("both", {"failure_strength": 0.5, "smoothness": 0.02})):
        model.reproduce(cons, **kw)
        plain, call = [], []
        for _ in range(max(3, R // 4)):
            plain.append(timeit(lambda: [model.reproduce(cons) for _ in range(100)], 1, warmup=0))
            call.append(timeit(lambda kw=kw: [model.reproduce(cons, **kw) for _ in range(100)], 1, warmup=0))
        p, c = sorted(plain)[len(plain) // 2], sorted(call)[len(call) // 2]
        ratios.append(c / p)
        add(f"100 calls with {name} per call", c, p, "100 plain calls", target=2 * p)
    return ratios


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: leave torch's default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    R = args.repeats
    rows = []

    def add(case, ours, baseline=None, base_name="", target=None):
        rows.append({"case": case, "ours_ms": ours, "baseline": base_name, "baseline_ms": baseline,
                     "ratio": (baseline / ours) if baseline else None, "target_ms": target})

    # --- model-level: one reproduction after fit, T=100, n=3
    task = make_task("hazard", seed=3, n=3)
    model = TLFSD(n_points=100).fit(task.successful, task.failed)
    cons = task.constraints
    model.reproduce(cons)
    add("reproduce, T=100 n=3 (after fit)", timeit(lambda: model.reproduce(cons), R), target=2.0)
    mtask = make_task("multimodal", seed=3, n=3)
    mm = TLFSD(n_points=100).fit(mtask.successful, mtask.failed)
    mm.reproduce(mtask.constraints)
    add(f"reproduce, T=100 n=3, multimodal ({len(mm.modes_)} modes)",
        timeit(lambda: mm.reproduce(mtask.constraints), R), target=2.0)
    fixed = TLFSD(n_points=100, failure_strength=0.5).fit(task.successful, task.failed)
    fixed.reproduce(cons)
    add("reproduce, T=100 n=3, failure_strength=0.5", timeit(lambda: fixed.reproduce(cons), R), target=2.0)

    ratios = per_call_rows(add, model, cons, R)

    # --- 1000 start points sharing constraint indices
    rng = np.random.default_rng(0)
    starts = cons[0] + 0.05 * task.scale * rng.standard_normal((1000, 3))
    many = {0: starts, -1: cons[-1]}
    loop_t = timeit(lambda: [model.reproduce({0: s, -1: cons[-1]}) for s in starts[:50]], 3, warmup=1) * 20
    add("1000 starts, shared indices, default", timeit(lambda: model.reproduce(many), R), loop_t,
        "loop of single reproduce (x1000)", target=10.0)
    add("1000 starts, shared indices, failure_strength=0.5", timeit(lambda: fixed.reproduce(many), R),
        target=10.0)

    # --- the clearance from the failed set: rescue tasks where it is active; Fig. 1; first reproductions
    clearance_rows_(add, R)
    fig1_rows(add, R)
    first_rows(add, R)

    # --- solver-level: 1000 independent problems T=100, n=3
    Hb = random_spd_band(1000, 100, 3)
    b = torch.randn(1000, 100, 3, dtype=torch.float64)
    ours = timeit(lambda: banded_cholesky(Hb).solve(b), R)
    x = banded_cholesky(Hb).solve(b)
    abs_ = scipy_banded(Hb)
    ref = scipy_loop(abs_[:5], b[:5])
    assert np.allclose(x[:5].numpy(), ref, rtol=1e-8, atol=1e-10), "solver disagrees with scipy"
    add("1000 independent problems T=100 n=3", ours, timeit(lambda: scipy_loop(abs_, b), 5, warmup=1),
        "scipy solveh_banded loop", target=60.0)
    add("  (same, naive per-step torch loop)", ours, timeit(lambda: naive_loop(Hb, b), 3, warmup=1),
        "naive torch loop")

    # --- long T, linear growth
    lin = {}
    for T in (1000, 2500, 5000, 10000, 20000):
        Hb1 = random_spd_band(1, T, 3)
        b1 = torch.randn(1, T, 3, dtype=torch.float64)
        lin[T] = timeit(lambda Hb1=Hb1, b1=b1: banded_cholesky(Hb1).solve(b1), max(5, R // 2))
    Hb1 = random_spd_band(1, 10000, 3)
    b1 = torch.randn(1, 10000, 3, dtype=torch.float64)
    add("T=10000 n=3 factor+solve", lin[10000], timeit(lambda: naive_loop(Hb1, b1), 2, warmup=1),
        "naive torch loop", target=30.0)
    for T, v in lin.items():
        add(f"  T={T} (ms per 1000 steps: {v / T * 1e3:.3f})", v)

    # --- GMM BIC sweep K=1..8 on 4 demos x 100 points (t, x, y, z)
    from sklearn.mixture import GaussianMixture

    from tlfsd_torch.mixture import fit_gmm

    S = TLFSD(n_points=100).fit(task.successful[:4] if len(task.successful) >= 4 else task.successful * 2, None)
    demos = S.successful_[:4]
    X = torch.cat([torch.cat([S.t_[:, None], d], 1) for d in demos]).double()
    Xn = X.numpy()
    var = Xn.var(0)
    ours_fit = lambda: fit_gmm(X, list(range(1, 9)), reg_covar=1e-6)
    sk = lambda: [GaussianMixture(k, covariance_type="full", reg_covar=1e-6 * float(var.min()), random_state=0).fit(Xn)
                  for k in range(1, 9)]
    t_ours = timeit(ours_fit, max(3, R // 4))
    t_sk = timeit(sk, max(3, R // 4))
    p = ours_fit()
    ll_ours = (p.log_likelihood / p.n_samples).tolist()
    ll_sk = [g.score(Xn) for g in sk()]
    add("GMM BIC sweep K=1..8, 4 demos x 100 pts", t_ours, t_sk, "sklearn GaussianMixture loop")

    print(f"tlfsd_torch core benchmark  (torch {torch.__version__}, threads={torch.get_num_threads()}, "
          f"{platform.processor() or platform.machine()})")
    print(f"{'case':<58}{'ours ms':>10}{'target':>8}{'baseline ms':>13}{'x faster':>10}  baseline")
    for r in rows:
        tgt = f"{r['target_ms']:.0f}" if r["target_ms"] else ""
        bl = f"{r['baseline_ms']:.1f}" if r["baseline_ms"] else ""
        ratio = f"{r['ratio']:.1f}" if r["ratio"] else ""
        print(f"{r['case']:<58}{r['ours_ms']:>10.3f}{tgt:>8}{bl:>13}{ratio:>10}  {r['baseline']}")
    print(f"per-call settings, 100 calls / 100 plain calls: {', '.join(f'{r:.2f}' for r in ratios)} "
          f"({'PASS' if max(ratios) <= 2 else 'FAIL'}: at most 2)")
    print("GMM mean log-likelihood per sample, K=1..8:")
    print("  ours   ", " ".join(f"{v:8.4f}" for v in ll_ours))
    print("  sklearn", " ".join(f"{v:8.4f}" for v in ll_sk))
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "core.json").write_text(json.dumps({"rows": rows, "gmm_ll_ours": ll_ours, "gmm_ll_sklearn": ll_sk,
                                               "linear_T_ms": lin, "per_call_ratios": ratios,
                                               "torch": torch.__version__, "threads": torch.get_num_threads()},
                                              indent=2))
    print(f"wrote {out / 'core.json'}")


if __name__ == "__main__":
    main()
