"""Benchmark of the batched block-banded Cholesky solver (tlfsd_torch.quadratic.solver).

Prints a table (case, ours ms, baseline ms, ratio = baseline / ours) and writes
benchmarks/results/solver.json. Baselines: scipy.linalg.solveh_banded (the block band converted to
scipy's scalar lower-banded storage, bandwidth (p+1) n - 1), a naive per-time-step torch block
Cholesky loop, dense torch.linalg.cholesky for small T, and the LAPACK/bmm path (``force_path("lapack")``, labelled
"old path": the batch-first cyclic reduction the solver uses for single small chains and blocks > 8).
Medians of repeated runs, float64, torch's default thread count unless --threads is given.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import scipy.linalg
import torch

from tlfsd_torch.quadratic.solver import banded_cholesky, force_path, super_blocks

F64 = torch.float64


def median_ms(fn, *, reps: int = 30, min_time: float = 0.3) -> float:
    fn()
    times = []
    t_end = time.perf_counter() + min_time
    while len(times) < reps or (time.perf_counter() < t_end and len(times) < 10 * reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def random_band(batch, T, p, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    Hb = 0.3 * torch.randn(*batch, T, p + 1, n, n, generator=g, dtype=F64)
    Hb[..., 0, :, :] += (2.0 * (p + 1) * n) * torch.eye(n, dtype=F64)  # diagonally dominant
    return Hb


def to_scipy_lower(Hb: torch.Tensor) -> np.ndarray:
    """Scalar lower-banded storage ``ab[i-k, k] = H[i, k]`` (i >= k) for solveh_banded."""
    T, p1, n, _ = Hb.shape
    p = p1 - 1
    H = Hb.numpy().copy()
    H[:, 0] = 0.5 * (H[:, 0] + H[:, 0].transpose(0, 2, 1))
    t, j, r, c = np.meshgrid(np.arange(T), np.arange(p + 1), np.arange(n), np.arange(n), indexing="ij")
    i, k = t * n + r, (t - j) * n + c
    keep = (t >= j) & (i >= k)
    ab = np.zeros(((p + 1) * n, T * n))
    ab[(i - k)[keep], k[keep]] = H[t[keep], j[keep], r[keep], c[keep]]
    return ab


def naive_loop_solve(Hb: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-time-step block Cholesky of the (super-)block tridiagonal form, then two sweeps."""
    T, p1, n, _ = Hb.shape
    p = max(p1 - 1, 1)
    N = -(-T // p)
    D, L = super_blocks(Hb[None], T, p1 - 1, n, N)
    D, L = D[0], L[0]
    m = D.shape[-1]
    bb = torch.cat([b, b.new_zeros(N * p - T, n)]).reshape(N, m, 1)
    Cs, Ws = [], []
    S = D[0]
    for i in range(N):
        if i > 0:
            W = torch.linalg.solve_triangular(Cs[-1], L[i].mT, upper=False)  # C_{i-1}^{-1} H[i-1, i]
            Ws.append(W)
            S = D[i] - W.mT @ W
        Cs.append(torch.linalg.cholesky(S))
    y = []
    for i in range(N):
        r = bb[i] if i == 0 else bb[i] - Ws[i - 1].mT @ y[-1]
        y.append(torch.linalg.solve_triangular(Cs[i], r, upper=False))
    x = [None] * N
    for i in reversed(range(N)):
        r = y[i] if i == N - 1 else y[i] - Ws[i] @ x[i + 1]
        x[i] = torch.linalg.solve_triangular(Cs[i].mT, r, upper=True)
    return torch.stack(x).reshape(N * p, n)[:T]


def ours(Hb, b):
    return banded_cholesky(Hb).solve(b)


def old_path(Hb, b):
    """The LAPACK/bmm path (batch-first cyclic reduction), forced."""
    with force_path("lapack"):
        return banded_cholesky(Hb).solve(b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    reps = 5 if args.quick else 30
    rows = []

    def add(case, ours_ms, base_name, base_ms):
        rows.append(
            {
                "case": case,
                "ours_ms": ours_ms,
                "baseline": base_name,
                "baseline_ms": base_ms,
                "ratio": (base_ms / ours_ms) if base_ms is not None else None,
            }
        )
        b_txt = f"{base_ms:10.3f}" if base_ms is not None else "       n/a"
        r_txt = f"{base_ms / ours_ms:7.2f}" if base_ms is not None else "    n/a"
        print(f"{case:<44s} {ours_ms:10.3f} {base_name:<22s} {b_txt} {r_txt}", flush=True)

    print(f"{'case':<44s} {'ours ms':>10s} {'baseline':<22s} {'base ms':>10s} {'ratio':>7s}")

    # single small problems, p = 1 and p = 2
    for T, n, p in [(100, 3, 1), (100, 2, 2)]:
        Hb, b = random_band((), T, p, n), torch.randn(T, n, dtype=F64)
        t_ours = median_ms(lambda Hb=Hb, b=b: ours(Hb, b), reps=reps * 10)
        case = f"single T={T} n={n} p={p} factor+solve"
        ab, bn = to_scipy_lower(Hb), b.numpy().reshape(-1)
        add(case, t_ours, "scipy solveh_banded", median_ms(
            lambda ab=ab, bn=bn: scipy.linalg.solveh_banded(ab, bn, lower=True), reps=reps * 10))
        add(case, t_ours, "naive torch loop", median_ms(lambda Hb=Hb, b=b: naive_loop_solve(Hb, b), reps=reps))
        from tlfsd_torch.quadratic.solver import band_to_dense

        H, bd = band_to_dense(Hb), b.reshape(-1, 1)
        add(case, t_ours, "dense torch cholesky", median_ms(
            lambda H=H, bd=bd: torch.cholesky_solve(bd, torch.linalg.cholesky(H)), reps=reps * 10))

    # 1000 independent problems
    T, n, p, B = 100, 3, 1, 1000
    Hb, b = random_band((B,), T, p, n), torch.randn(B, T, n, dtype=F64)
    t_ours = median_ms(lambda: ours(Hb, b), reps=reps)
    abs_ = [to_scipy_lower(Hb[i]) for i in range(B)]
    bns = b.numpy().reshape(B, -1)
    add(f"batch {B} T={T} n={n} p={p} factor+solve", t_ours, "scipy loop x1000", median_ms(
        lambda: [scipy.linalg.solveh_banded(abs_[i], bns[i], lower=True) for i in range(B)],
        reps=max(reps // 3, 3)))
    add(f"batch {B} T={T} n={n} p={p} factor+solve", t_ours, "old path", median_ms(
        lambda: old_path(Hb, b), reps=max(reps // 3, 3)))

    # the model's reproduce() hot path: solve() with a cached factor, batch of small problems
    for Bm, pm, nm in [(16, 1, 2), (112, 1, 3), (112, 2, 3)]:
        Hm, bm = random_band((Bm,), T, pm, nm), torch.randn(Bm, T, nm, 1, dtype=F64)
        fm = banded_cholesky(Hm)
        with force_path("lapack"):
            fo = banded_cholesky(Hm)
        add(f"  solve only, batch {Bm} T={T} n={nm} p={pm} R=1", median_ms(lambda f=fm, x=bm: f.solve(x), reps=reps),
            "old path", median_ms(lambda f=fo, x=bm: f.solve(x), reps=reps))

    # one factor, 1000 right-hand sides
    R = 1000
    Hb, Bm = random_band((), T, p, n), torch.randn(T, n, R, dtype=F64)
    fac = banded_cholesky(Hb)
    ab, bn = to_scipy_lower(Hb), Bm.numpy().reshape(T * n, R)
    add(f"1 factor + {R} rhs T={T} n={n} p={p}", median_ms(lambda: ours(Hb, Bm), reps=reps),
        "scipy solveh_banded", median_ms(lambda: scipy.linalg.solveh_banded(ab, bn, lower=True), reps=reps))
    add(f"  solve only, {R} rhs (factor reused)", median_ms(lambda: fac.solve(Bm), reps=reps),
        "scipy solveh_banded", None)

    # long chains: linear in T
    for T in [1000, 2000, 5000, 10000, 20000]:
        Hb, b = random_band((), T, 1, 3), torch.randn(T, 3, dtype=F64)
        ab, bn = to_scipy_lower(Hb), b.numpy().reshape(-1)
        t_ours = median_ms(lambda Hb=Hb, b=b: ours(Hb, b), reps=reps)
        add(f"single T={T} n=3 p=1 factor+solve ({t_ours / T * 1e3:.2f} us/step)", t_ours,
            "scipy solveh_banded",
            median_ms(lambda ab=ab, bn=bn: scipy.linalg.solveh_banded(ab, bn, lower=True), reps=reps))
        if T == 10000:
            add(f"single T={T} n=3 p=1 factor+solve", t_ours, "old path",
                median_ms(lambda Hb=Hb, b=b: old_path(Hb, b), reps=reps))
        if T == 1000:
            add(f"single T={T} n=3 p=1 factor+solve", t_ours, "naive torch loop",
                median_ms(lambda Hb=Hb, b=b: naive_loop_solve(Hb, b), reps=3))

    out = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "load_average": os.getloadavg(),
        "rows": rows,
    }
    path = Path(__file__).resolve().parent / "results" / "solver.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"threads={torch.get_num_threads()} load average={os.getloadavg()}; wrote {path}")


if __name__ == "__main__":
    main()
