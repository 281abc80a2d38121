"""tlfsd_torch.tlfsd.direct: gradients of reproductions (alpha, smoothness, failure strength, values) vs differences."""

import pytest
import torch

from tlfsd_torch import TLFSD
from tlfsd_torch.errors import InputError
from tlfsd_torch.tasks import make_task

ALL = ("cartesian", "tangent", "laplacian")
REL = 1e-5


@pytest.fixture(scope="module")
def task():
    return make_task("multimodal", 3, n=2)


def central(f, x, h_rel=1e-5):
    x = x.detach().clone()
    flat = x.reshape(-1)
    out = torch.empty_like(flat)
    for j in range(flat.numel()):
        h = h_rel * max(1.0, abs(float(flat[j])))
        xp, xm = flat.clone(), flat.clone()
        xp[j] += h
        xm[j] -= h
        out[j] = (f(xp.reshape(x.shape)) - f(xm.reshape(x.shape))) / (2 * h)
    return out.reshape(x.shape)


def rel_err(a, b):
    return float((a - b).norm() / b.norm().clamp_min(1e-300))


@pytest.mark.parametrize("coords,mode", [(ALL, "exact"), (ALL, "penalty"), (("cartesian",), "exact")])
def test_hyperparameter_gradients_match_central_differences(task, coords, mode):
    m = TLFSD(n_points=30, coordinates=coords, constraint_mode=mode).fit(task.successful, task.failed)
    cons = task.constraints
    r = torch.randn(30, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    al = torch.tensor([0.3, 0.5, 0.2][: len(coords)], dtype=torch.float64)
    sm = torch.tensor(0.02, dtype=torch.float64)
    fs = torch.tensor(0.6, dtype=torch.float64)

    def loss(a, s, f):
        return (m.reproduce(cons, alpha=a, smoothness=s, failure_strength=f) * r).sum()

    leaves = [x.clone().requires_grad_(True) for x in (al, sm, fs)]
    grads = torch.autograd.grad(loss(*leaves), leaves)
    checks = [(0, "alpha")] if len(coords) > 1 else []
    checks += [(1, "smoothness"), (2, "failure_strength")]
    for i, name in checks:
        def f(v, i=i):
            args = [al, sm, fs]
            args[i] = v
            return float(loss(*args))
        fd = central(f, [al, sm, fs][i])
        assert rel_err(grads[i], fd) < REL, name
    if len(coords) == 1:
        # one coordinate: only ratios of alpha matter, so its gradient vanishes
        assert float(grads[0].abs().max()) < 1e-9 * float(grads[1].abs().max())


def test_eta_critical_gradient(task):
    # eta* as a function of smoothness: the Rayleigh-quotient derivative vs differences of the bisection
    m = TLFSD(n_points=30, coordinates=ALL).fit(task.successful, task.failed)
    s0 = torch.tensor(0.02, dtype=torch.float64, requires_grad=True)
    _, info = m.reproduce(task.constraints, return_info=True, smoothness=s0)
    (g,) = torch.autograd.grad(info["eta_critical"], s0)

    def f(s):
        _, inf = m.reproduce(task.constraints, return_info=True, smoothness=s)
        return float(inf["eta_critical"])
    fd = central(f, s0.detach(), h_rel=1e-4)
    assert rel_err(g, fd) < REL


def test_constraint_value_gradients_match_central_differences(task):
    m = TLFSD(n_points=30, coordinates=ALL).fit(task.successful, task.failed)
    start = torch.as_tensor(task.constraints[0], dtype=torch.float64)
    goal = torch.as_tensor(task.constraints[max(task.constraints)], dtype=torch.float64)
    r = torch.randn(30, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    for direct in (False, True):
        kw = {"smoothness": torch.tensor(0.004, dtype=torch.float64)} if direct else {}
        s = start.clone().requires_grad_(True)
        (g,) = torch.autograd.grad((m.reproduce({0: s, -1: goal}, **kw) * r).sum(), s)
        fd = central(lambda v, kw=kw: float((m.reproduce({0: v, -1: goal}, **kw) * r).sum()), start)
        assert rel_err(g, fd) < REL


def test_failed_only_gradients(task):
    m = TLFSD(n_points=30, failure="weight").fit(None, task.failed)  # the quadratic alone
    cons = {0: task.constraints[0], -1: task.constraints[max(task.constraints)]}
    r = torch.randn(30, 2, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    s0 = torch.tensor(0.05, dtype=torch.float64)
    f0 = torch.tensor(0.5, dtype=torch.float64)
    leaves = [s0.clone().requires_grad_(True), f0.clone().requires_grad_(True)]
    g = torch.autograd.grad((m.reproduce(cons, smoothness=leaves[0], failure_strength=leaves[1]) * r).sum(), leaves)
    fd_s = central(lambda v: float((m.reproduce(cons, smoothness=v, failure_strength=f0) * r).sum()), s0)
    fd_f = central(lambda v: float((m.reproduce(cons, smoothness=s0, failure_strength=v) * r).sum()), f0)
    # failed only: A = lambda L and eta* is proportional to lambda, so the solution does not depend on
    # the smoothness at all (both derivatives vanish); the failure strength matters
    scale = float(fd_f.abs()) + 1.0
    assert float(g[0].abs()) < 1e-8 * scale and float(fd_s.abs()) < 1e-6 * scale
    assert rel_err(g[1], fd_f) < REL


def test_direct_path_equals_cached_path(task):
    m = TLFSD(n_points=30, coordinates=ALL).fit(task.successful, task.failed)
    X0, i0 = m.reproduce(task.constraints, return_info=True)
    X1, i1 = m.reproduce(task.constraints, return_info=True, alpha=torch.tensor(m.alpha, dtype=torch.float64))
    assert torch.allclose(X0, X1, atol=1e-9 * float(X0.abs().max()))
    assert int(i0["mode"]) == int(i1["mode"])


def test_bad_overrides(task):
    m = TLFSD(n_points=30, coordinates=ALL).fit(task.successful, task.failed)
    with pytest.raises(InputError):
        m.reproduce(task.constraints, alpha=torch.tensor([1.0, 2.0]))
    with pytest.raises(InputError):
        m.reproduce(task.constraints, smoothness=-1.0)
    with pytest.raises(InputError):
        m.reproduce(task.constraints, failure_strength=1.0)
