"""eta* (tlfsd_torch.tlfsd.certificate.critical_eta) against dense generalised eigenvalues."""

import numpy as np
import pytest
import torch

import tlfsd_torch.tlfsd.certificate as cert
from tlfsd_torch import TLFSD
from tlfsd_torch.quadratic.solver import band_to_dense, banded_cholesky
from tlfsd_torch.tasks import make_task
from tlfsd_torch.tlfsd.plan import model_terms, treatment_of
from tlfsd_torch.tlfsd.solve import parse


@pytest.fixture(scope="module")
def bands():
    task = make_task("hazard", seed=4, n=2)
    m = TLFSD(n_points=30).fit(task.successful, task.failed)
    p = m.problem()
    terms = model_terms(p)
    cons = parse(p, task.constraints)
    return terms.A, terms.F, cons, treatment_of(p, terms)


def dense_eta_star(Ae, Fe, free):
    """``1 / lambda_max(L^-1 F L^-T)`` on the free unknowns, ``A = L L^T`` (numpy)."""
    A = band_to_dense(Ae).numpy()[np.ix_(free, free)]
    F = band_to_dense(Fe).numpy()[np.ix_(free, free)]
    Li = np.linalg.inv(np.linalg.cholesky(A))
    return 1.0 / np.linalg.eigvalsh(Li @ F @ Li.T).max()


def test_critical_eta_equals_the_dense_generalised_eigenvalue(bands):
    A, F, cons, treatment = bands
    ec = cert.critical_eta(A, F, cons, treatment)
    Ae, Fe = treatment.matrix(A, cons), treatment.curvature(F, cons)
    T, n = A.shape[1], A.shape[-1]
    free = np.ones(T * n, dtype=bool)
    for i in cons.index.tolist():
        free[i * n:(i + 1) * n] = False
    for c in range(A.shape[0]):
        ref = dense_eta_star(Ae[c], Fe[c], free)
        assert float(ec[c]) <= ref * (1 + 1e-12) and float(ec[c]) == pytest.approx(ref, rel=2e-9)
    assert bool(banded_cholesky(Ae - ec[:, None, None, None, None] * Fe).ok.all())  # certified from below


def test_quotient_step_gives_the_bisections_value(bands, monkeypatch):
    A, F, cons, treatment = bands
    calls = []
    real = cert.banded_cholesky
    monkeypatch.setattr(cert, "banded_cholesky", lambda *a, **k: calls.append(1) or real(*a, **k))
    fast = cert.critical_eta(A, F, cons, treatment)
    n_fast = len(calls)
    monkeypatch.setattr(cert, "QUOTIENT_RTOL", 0.0)  # pure bisection
    slow = cert.critical_eta(A, F, cons, treatment)
    assert torch.allclose(fast, slow, rtol=2e-9, atol=0)
    assert n_fast < len(calls) - n_fast  # the quotient saves factorisation rounds
