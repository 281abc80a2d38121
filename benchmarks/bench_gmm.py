"""Benchmark: BIC sweep K = 1..8 in one batched EM call vs scikit-learn's loop.

4 demonstrations x 100 points in (t, x, y, z) (N = 400, D = 4), standardised so that our relative
``reg_covar`` equals scikit-learn's absolute one. Timings are the minimum over interleaved repeats
(robust to other load on the machine). Writes benchmarks/results/gmm.json.

    python benchmarks/bench_gmm.py [--repeats 7] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from tlfsd_torch.mixture import fit_gmm, select_n_components


def make_data(seed: int = 0, n_demos: int = 4, T: int = 100) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)
    out = []
    for _ in range(n_demos):
        x = np.sin(2 * np.pi * t) + 0.1 * rng.standard_normal() + 0.02 * rng.standard_normal(T)
        y = np.cos(np.pi * t) * (1 + 0.1 * rng.standard_normal()) + 0.02 * rng.standard_normal(T)
        z = t**2 + 0.05 * rng.standard_normal() * t + 0.02 * rng.standard_normal(T)
        out.append(np.stack([t, x, y, z], 1))
    X = np.concatenate(out)
    return (X - X.mean(0)) / X.std(0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch default)")
    ap.add_argument("--batch8", action="store_true", help="also time B=8 data sets (the model's call)")
    ap.add_argument("--seeds", type=int, default=4, help="data seeds of the per-K log-likelihood table")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "gmm.json"))
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    from sklearn.mixture import GaussianMixture

    X = make_data()
    Xt = torch.tensor(X)
    ks = list(range(1, 9))
    reg = 1e-6

    def ours(n_init=None):
        kw = {} if n_init is None else {"n_init": n_init}  # None: the defaults (what the model uses)
        p = fit_gmm(Xt, ks, reg_covar=reg, **kw)
        select_n_components(p)
        return p

    XB = torch.stack([torch.tensor(make_data(seed=s)) for s in range(8)])  # the model's batched call

    def ours_b8():
        return select_n_components(fit_gmm(XB, ks, reg_covar=reg))

    def sk_b8():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return [GaussianMixture(k, covariance_type="full", reg_covar=reg, init_params="k-means++",
                                    random_state=0).fit(Xb) for Xb in XB.numpy() for k in ks]

    def sk():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return [GaussianMixture(k, covariance_type="full", reg_covar=reg, init_params="k-means++",
                                    random_state=0).fit(X) for k in ks]

    runs = {"ours_default": ours, "ours_n_init8": lambda: ours(8), "sklearn": sk}
    if args.batch8:
        runs.update({"ours_B8": ours_b8, "sklearn_B8": sk_b8})
    times = {k: [] for k in runs}
    res = {k: f() for k, f in runs.items()}  # warm-up
    for _ in range(args.repeats):
        for name, f in runs.items():  # interleaved, so load changes hit every method alike
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    ms = {k: 1e3 * min(v) for k, v in times.items()}
    ll = {k: res[k].mean_log_likelihood().tolist() for k in ("ours_default", "ours_n_init8")}
    ll["sklearn"] = [g.score(X) for g in res["sklearn"]]
    bic = {k: res[k].bic().tolist() for k in ("ours_default", "ours_n_init8")}
    bic["sklearn"] = [g.bic(X) for g in res["sklearn"]]
    iters = {k: res[k].n_iter.tolist() for k in ("ours_default", "ours_n_init8")}
    iters["sklearn"] = [g.n_iter_ for g in res["sklearn"]]

    print(f"N={len(X)} D={X.shape[1]} K={ks[0]}..{ks[-1]} torch threads={torch.get_num_threads()} "
          f"(min of {args.repeats} interleaved repeats)")
    for k, v in ms.items():
        ref = ms["sklearn_B8"] if k.endswith("B8") else ms["sklearn"]
        print(f"  {k:14s} {v:9.1f} ms   speed-up vs sklearn x{ref / v:5.2f}")
    print("  EM iterations per K:", {k: v for k, v in iters.items()})
    print("\n   K | mean log-likelihood per sample               | BIC")
    print("     |   default    n_init8    sklearn              |   default    n_init8    sklearn")
    for i, k in enumerate(ks):
        print(f"  {k:2d} | {ll['ours_default'][i]:9.4f} {ll['ours_n_init8'][i]:9.4f} {ll['sklearn'][i]:9.4f}"
              f"              | {bic['ours_default'][i]:9.1f} {bic['ours_n_init8'][i]:9.1f} {bic['sklearn'][i]:9.1f}")
    # per-K log-likelihood of the defaults vs sklearn on several data sets like the one above
    seed_ll = {}
    print("\n  mean log-likelihood per sample, default minus sklearn k-means++, per K")
    for s in range(args.seeds):
        Xs_ = make_data(seed=s)
        o = fit_gmm(torch.tensor(Xs_), ks, reg_covar=reg).mean_log_likelihood().numpy()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            g = np.array([GaussianMixture(k, covariance_type="full", reg_covar=reg, init_params="k-means++",
                                          random_state=0).fit(Xs_).score(Xs_) for k in ks])
        seed_ll[s] = {"ours_default": o.tolist(), "sklearn": g.tolist()}
        print(f"  seed {s}: " + " ".join(f"{d:+.4f}" for d in o - g))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        "setup": {"N": len(X), "D": X.shape[1], "ks": ks, "reg_covar": reg, "repeats": args.repeats,
                  "torch_threads": torch.get_num_threads(), "torch": torch.__version__},
        "time_ms_min": ms, "time_ms_all": {k: [1e3 * t for t in v] for k, v in times.items()},
        "mean_log_likelihood": ll, "bic": bic, "n_iter": iters, "mean_log_likelihood_by_seed": seed_ll,
        "ll_no_worse_than_sklearn": {k: bool(np.all(np.array(ll[k]) >= np.array(ll["sklearn"]) - 1e-9))
                                     for k in ("ours_default", "ours_n_init8")},
    }, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
