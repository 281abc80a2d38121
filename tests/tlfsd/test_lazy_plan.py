"""Lazy plans (tlfsd_torch.tlfsd.plan): the chosen modes' plan equals the all-modes plan's rows."""

import torch

from tlfsd_torch import TLFSD
from tlfsd_torch.tasks import make_task
from tlfsd_torch.tlfsd.solve import parse, plan_for, selection_for


def test_plan_of_one_mode_is_the_full_plans_row_and_selection_its_first_weight():
    task = make_task("multimodal", 3, n=2)
    m = TLFSD(n_points=40).fit(task.successful, task.failed)
    p = m.problem()
    cons = parse(p, task.constraints)
    full, _ = plan_for(p, cons)
    sel = selection_for(p, cons)
    C = full.etas.shape[0]
    assert C == len(m.modes_) > 2
    scale = float(full.basis0.abs().max())
    assert torch.allclose(sel.basis0, full.basis0[:, 0], rtol=0, atol=1e-12 * scale)
    assert torch.allclose(sel.basisK, full.basisK[:, 0], rtol=0, atol=1e-12)
    for c in (0, C - 1):
        one, _ = plan_for(p, cons, torch.tensor([c]))
        assert one.modes.tolist() == [c]
        assert torch.equal(one.H[0], full.H[c])
        assert torch.allclose(one.eta_critical[0], full.eta_critical[c], rtol=1e-12)
        assert torch.allclose(one.basis0[0], full.basis0[c], rtol=0, atol=1e-12 * scale)
        assert one.terms.lams == (full.terms.lams[c],)


def test_batched_starts_in_several_modes_match_single_calls():
    task = make_task("multimodal", 3, n=2)
    m = TLFSD(n_points=40).fit(task.successful, task.failed)
    c0, c1 = task.constraints[0], task.constraints[-1]
    L = float(torch.as_tensor(c1 - c0).norm())
    gen = torch.Generator().manual_seed(0)
    starts = torch.as_tensor(c0) + 0.3 * L * torch.randn(12, 2, generator=gen, dtype=torch.float64)
    X, info = m.reproduce({0: starts, -1: c1}, return_info=True)
    assert len(set(info["mode"].tolist())) >= 2  # the batch's plan holds several modes
    for i in range(starts.shape[0]):
        Xi, ii = m.reproduce({0: starts[i], -1: c1}, return_info=True)
        assert int(ii["mode"]) == int(info["mode"][i])
        assert torch.allclose(Xi, X[i], rtol=0, atol=1e-9 * L)
