"""Tests of the batched block-banded Cholesky solver against dense torch.linalg."""

from __future__ import annotations

import pytest
import torch

from tlfsd_torch.errors import InputError, NotPositiveDefiniteError
from tlfsd_torch.quadratic.solver import (
    BandedCholesky,
    band_matvec,
    band_to_dense,
    banded_cholesky,
    choose_path,
    dense_to_band,
    force_path,
    is_positive_definite,
    solve_banded,
)

F64 = torch.float64


def random_band(batch, T, p, n, *, seed=0, dtype=F64, margin=1.0):
    """Random SPD block-banded matrix: random band made diagonally dominant."""
    g = torch.Generator().manual_seed(seed)
    Hb = torch.randn(*batch, T, p + 1, n, n, generator=g, dtype=F64)
    H = band_to_dense(Hb)
    H = H + torch.diag_embed(H.abs().sum(-1) + margin)
    return dense_to_band(H, n, p).to(dtype)


def nearly_singular_band(batch, T, p, n, *, seed=0, rel=1e-4):
    """SPD band whose smallest eigenvalue is ``rel`` times the largest."""
    Hb = random_band(batch, T, p, n, seed=seed, margin=0.0)
    H = band_to_dense(Hb)
    ev = torch.linalg.eigvalsh(H)
    shift = ev[..., 0] - rel * ev[..., -1]
    H = H - shift[..., None, None] * torch.eye(H.shape[-1], dtype=F64)
    return dense_to_band(H, n, p)


def rel_err(a, b):
    return ((a - b).norm() / b.norm().clamp_min(1e-300)).item()


CASES = [(T, n, p) for T in (1, 2, 3, 7, 64, 100) for n in (1, 2, 3) for p in (0, 1, 2, 3)]


@pytest.mark.parametrize("T,n,p", CASES)
@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_solve_matches_dense(T, n, p, batch):
    Hb = random_band(batch, T, p, n, seed=T * 100 + n * 10 + p)
    H = band_to_dense(Hb)
    b = torch.randn(*batch, T, n, dtype=F64)
    fac = banded_cholesky(Hb)
    assert fac.ok.shape == batch and bool(fac.ok.all())
    x = fac.solve(b)
    xd = torch.linalg.solve(H, b.reshape(*batch, T * n, 1)).reshape(*batch, T, n)
    assert x.shape == b.shape
    assert rel_err(x, xd) < 1e-10
    # logdet against slogdet
    sign, ld = torch.linalg.slogdet(H)
    assert bool((sign > 0).all())
    torch.testing.assert_close(fac.logdet(), ld, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("T,n,p", [(1, 2, 1), (7, 3, 1), (64, 2, 2), (100, 3, 1), (33, 1, 3)])
def test_nearly_singular(T, n, p):
    Hb = nearly_singular_band((3,), T, p, n, seed=T + p)
    H = band_to_dense(Hb)
    b = torch.randn(3, T, n, dtype=F64)
    x = banded_cholesky(Hb, check=True).solve(b)
    xd = torch.linalg.solve(H, b.reshape(3, T * n, 1)).reshape(3, T, n)
    # cond(H) = 1e4: both solutions are accurate to ~1e-12
    assert rel_err(x, xd) < 1e-10
    # and the residual is tiny
    assert rel_err(band_matvec(Hb, x), b) < 1e-10


@pytest.mark.parametrize("p", [0, 1, 2])
def test_multiple_rhs_and_broadcasting(p):
    T, n, R = 20, 3, 4
    Hb = random_band((2, 1), T, p, n, seed=p)
    H = band_to_dense(Hb)
    fac = banded_cholesky(Hb)
    # R columns with the factor's batch
    B = torch.randn(2, 1, T, n, R, dtype=F64)
    X = fac.solve(B)
    Xd = torch.linalg.solve(H, B.reshape(2, 1, T * n, R)).reshape(X.shape)
    assert rel_err(X, Xd) < 1e-10
    # rhs batch (2, 5) broadcasting against factor batch (2, 1)
    b = torch.randn(2, 5, T, n, dtype=F64)
    x = fac.solve(b)
    assert x.shape == (2, 5, T, n)
    xd = torch.linalg.solve(H, b.reshape(2, 5, T * n, 1)).reshape(x.shape)
    assert rel_err(x, xd) < 1e-10
    # rhs without batch against a batched factor
    b0 = torch.randn(T, n, dtype=F64)
    x0 = fac.solve(b0)
    assert x0.shape == (2, 1, T, n)
    assert rel_err(x0, torch.linalg.solve(H, b0.reshape(T * n)).reshape(x0.shape)) < 1e-10
    # one factor, batched rhs (folded into columns)
    fac1 = banded_cholesky(Hb[0, 0])
    y = fac1.solve(b)
    yd = torch.linalg.solve(H[0, 0], b.reshape(2, 5, T * n, 1)).reshape(y.shape)
    assert rel_err(y, yd) < 1e-10


def test_columns_keyword_disambiguates():
    T = n = 3
    Hb = random_band((), T, 1, n)
    H = band_to_dense(Hb)
    B = torch.randn(T, n, n, dtype=F64)  # (T, n, R) with R == n == T: ambiguous shape
    X = banded_cholesky(Hb).solve(B, columns=True)
    assert rel_err(X, torch.linalg.solve(H, B.reshape(T * n, n)).reshape(T, n, n)) < 1e-10
    x = banded_cholesky(Hb).solve(B, columns=False)  # batch of 3 vectors
    assert rel_err(x, torch.linalg.solve(H, B.reshape(3, T * n, 1)).reshape(3, T, n)) < 1e-10


@pytest.mark.parametrize("T,n,p", [(1, 2, 1), (5, 2, 1), (16, 3, 1), (9, 2, 2), (10, 1, 3), (6, 2, 0)])
def test_ok_exact_on_indefinite(T, n, p):
    Hb = random_band((), T, p, n, seed=7 * T + p, margin=0.0)
    H = band_to_dense(Hb)
    lam = torch.linalg.eigvalsh(H)[0].item()
    eye = torch.eye(T * n, dtype=F64)
    cs = [lam * (1 - 1e-6), lam * (1 + 1e-6), 0.0, lam * 0.5, lam * 2.0, lam * (1 + 1e-3)]
    Hs = torch.stack([H - c * eye for c in cs])
    Hbs = dense_to_band(Hs, n, p)
    expected = torch.linalg.eigvalsh(Hs)[:, 0] > 0
    assert expected.tolist() == [True, False, True, True, False, False]
    fac = banded_cholesky(Hbs)
    assert fac.ok.tolist() == expected.tolist()
    assert is_positive_definite(Hbs).tolist() == expected.tolist()
    # not-ok elements give NaN, ok ones are untouched by the failures in the same batch
    b = torch.randn(len(cs), T, n, dtype=F64)
    x = fac.solve(b)
    assert bool(torch.isnan(x[~expected]).all())
    assert bool(torch.isfinite(x[expected]).all())
    xd = torch.linalg.solve(Hs[expected], b[expected].reshape(-1, T * n, 1)).reshape(-1, T, n)
    assert rel_err(x[expected], xd) < 1e-8
    assert bool(torch.isnan(fac.logdet()[~expected]).all())
    assert bool(torch.isnan(fac.solve_sqrt_t(b)[~expected]).all())
    with pytest.raises(NotPositiveDefiniteError, match=r"batch element \(1,\)"):
        banded_cholesky(Hbs, check=True)
    with pytest.raises(NotPositiveDefiniteError):
        solve_banded(Hbs, b)
    with pytest.raises(ValueError):  # NotPositiveDefiniteError is a ValueError
        banded_cholesky(Hbs[1], check=True)


def test_ok_false_on_mixed_2d_batch_names_index():
    Hb = random_band((2, 3), 12, 1, 2, seed=3)
    H = band_to_dense(Hb)
    H[1, 2] = H[1, 2] - 1e3 * torch.eye(24, dtype=F64)
    Hb2 = dense_to_band(H, 2, 1)
    fac = banded_cholesky(Hb2)
    assert fac.ok.tolist() == [[True, True, True], [True, True, False]]
    with pytest.raises(NotPositiveDefiniteError, match=r"\(1, 2\)"):
        banded_cholesky(Hb2, check=True)


def test_gradients_finite_with_failed_elements():
    Hb = random_band((2,), 8, 1, 2, seed=5)
    H = band_to_dense(Hb)
    H[1] = H[1] - 1e3 * torch.eye(16, dtype=F64)
    Hb2 = dense_to_band(H, 2, 1).requires_grad_(True)
    fac = banded_cholesky(Hb2)
    x = fac.solve(torch.ones(2, 8, 2, dtype=F64))
    loss = torch.where(fac.ok[:, None, None], x, 0.0).sum()
    loss.backward()
    assert bool(torch.isfinite(Hb2.grad).all())
    assert bool((Hb2.grad[1] == 0).all())


@pytest.mark.parametrize("T,n,p", [(1, 2, 1), (6, 2, 1), (9, 3, 1), (8, 2, 2), (7, 1, 3), (5, 2, 0), (31, 1, 1)])
def test_solve_sqrt_t(T, n, p):
    Hb = random_band((2,), T, p, n, seed=T * n + p)
    H = band_to_dense(Hb)
    fac = banded_cholesky(Hb)
    Z = torch.eye(T * n, dtype=F64).reshape(T, n, T * n)
    Y = fac.solve_sqrt_t(Z, columns=True).reshape(2, T * n, T * n)
    assert rel_err(Y @ Y.mT, torch.linalg.inv(H)) < 1e-10
    # y = U^{-1} z with H = U^T U: U^T U Y = U^T, i.e. H Y Y^T = I already checked; also Y^T H Y = I
    assert rel_err(Y.mT @ H @ Y, torch.eye(T * n, dtype=F64).expand(2, -1, -1)) < 1e-10


@pytest.mark.parametrize("T,n,p", [(1, 1, 0), (4, 2, 1), (7, 3, 2), (5, 2, 3), (2, 2, 4)])
def test_band_round_trip_and_matvec(T, n, p):
    g = torch.Generator().manual_seed(1)
    Hb = torch.randn(3, T, p + 1, n, n, generator=g, dtype=F64)
    H = band_to_dense(Hb)
    assert H.shape == (3, T * n, T * n)
    torch.testing.assert_close(H, H.mT)
    Hb2 = dense_to_band(H, n, p)
    torch.testing.assert_close(band_to_dense(Hb2), H)
    # dense_to_band zeroes the ignored entries and symmetrises the diagonal blocks
    valid = (torch.arange(T)[:, None] >= torch.arange(p + 1)[None, :])[..., None, None]
    ref = torch.where(valid, Hb, 0.0)
    ref[..., 0, :, :] = 0.5 * (ref[..., 0, :, :] + ref[..., 0, :, :].mT)
    torch.testing.assert_close(Hb2, ref)
    x = torch.randn(3, T, n, dtype=F64)
    torch.testing.assert_close(band_matvec(Hb, x), (H @ x.reshape(3, T * n, 1)).reshape(3, T, n))
    X = torch.randn(3, T, n, 2, dtype=F64)
    HX = (H @ X.reshape(3, T * n, 2)).reshape(3, T, n, 2)
    torch.testing.assert_close(band_matvec(Hb, X, columns=True), HX)


def test_dense_to_band_drops_outside_band():
    H = torch.randn(12, 12, dtype=F64)
    H = H + H.mT
    Hb = dense_to_band(H, 2, 1)
    D = band_to_dense(Hb)
    blocks = (torch.arange(12)[:, None] // 2 - torch.arange(12)[None, :] // 2).abs()
    torch.testing.assert_close(D, torch.where(blocks <= 1, H, 0.0))


@pytest.mark.parametrize("T,n,p", [(3, 2, 1), (5, 1, 2), (2, 2, 0)])
def test_gradcheck(T, n, p):
    Hb = random_band((), T, p, n, seed=11).requires_grad_(True)
    b = torch.randn(T, n, 2, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda A, y: banded_cholesky(A).solve(y), (Hb, b))
    assert torch.autograd.gradcheck(lambda A: banded_cholesky(A).logdet(), (Hb,))
    assert torch.autograd.gradcheck(lambda A, y: banded_cholesky(A).solve_sqrt_t(y), (Hb, b))


def test_gradient_matches_dense():
    T, n, p = 9, 2, 2
    Hb = random_band((), T, p, n, seed=2).requires_grad_(True)
    b = torch.randn(T, n, dtype=F64, requires_grad=True)
    w = torch.randn(T, n, dtype=F64)
    (banded_cholesky(Hb).solve(b) * w).sum().backward()
    Hb2 = Hb.detach().clone().requires_grad_(True)
    b2 = b.detach().clone().requires_grad_(True)
    xd = torch.linalg.solve(band_to_dense(Hb2), b2.reshape(-1)).reshape(T, n)
    (xd * w).sum().backward()
    torch.testing.assert_close(Hb.grad, Hb2.grad)
    torch.testing.assert_close(b.grad, b2.grad)


def test_float32_and_dtype_preserved():
    Hb = random_band((4,), 50, 1, 3, seed=9, dtype=torch.float32)
    b = torch.randn(4, 50, 3, dtype=torch.float32)
    fac = banded_cholesky(Hb)
    x = fac.solve(b)
    assert x.dtype == torch.float32 and x.device == Hb.device
    assert fac.logdet().dtype == torch.float32
    xd = torch.linalg.solve(band_to_dense(Hb.double()), b.double().reshape(4, 150, 1)).reshape(4, 50, 3)
    assert rel_err(x.double(), xd) < 1e-5
    assert solve_banded(Hb, b).dtype == torch.float32


def test_large_T_linear_and_accurate():
    T, n, p = 3000, 3, 1
    Hb = random_band((), T, p, n, seed=4)
    x_true = torch.randn(T, n, dtype=F64)
    b = band_matvec(Hb, x_true)
    x = solve_banded(Hb, b)
    assert rel_err(x, x_true) < 1e-10
    # batch big enough to take the unrolled triangular-solve path
    Hb2 = random_band((40,), 200, 1, 3, seed=6)
    x2 = torch.randn(40, 200, 3, dtype=F64)
    assert rel_err(solve_banded(Hb2, band_matvec(Hb2, x2)), x2) < 1e-10


def test_input_errors():
    with pytest.raises(InputError):
        banded_cholesky(torch.zeros(3, 2, 2))
    with pytest.raises(InputError):
        banded_cholesky(torch.zeros(3, 2, 2, 3))
    fac = banded_cholesky(random_band((), 4, 1, 2))
    assert isinstance(fac, BandedCholesky)
    with pytest.raises(InputError):
        fac.solve(torch.zeros(5, 2, dtype=F64))
    with pytest.raises(InputError):
        banded_cholesky(random_band((3,), 4, 1, 2)).solve(torch.zeros(2, 4, 2, dtype=F64))
    with pytest.raises(InputError):
        dense_to_band(torch.zeros(5, 5), 2, 1)


# ----------------------------------------------------------------------------------------------
# The three factorisation paths (LAPACK/bmm cyclic reduction, batch-last cyclic reduction,
# batch-last sequential sweep) must agree; each is forced through solver.force_path.
# ----------------------------------------------------------------------------------------------

PATHS = ["lapack", "cr", "seq"]


@pytest.fixture(params=PATHS)
def path(request):
    with force_path(request.param):
        yield request.param


@pytest.mark.parametrize("T,n,p", [(1, 3, 1), (2, 2, 1), (7, 3, 1), (64, 2, 2), (100, 3, 1), (33, 1, 3), (10, 2, 0)])
@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_paths_match_dense(path, T, n, p, batch):
    Hb = random_band(batch, T, p, n, seed=T + 10 * n + p)
    H = band_to_dense(Hb)
    fac = banded_cholesky(Hb)
    assert bool(fac.ok.all())
    B = torch.randn(*batch, T, n, 3, dtype=F64)
    X = fac.solve(B)
    Xd = torch.linalg.solve(H, B.reshape(*batch, T * n, 3)).reshape(X.shape)
    assert rel_err(X, Xd) < 1e-10
    torch.testing.assert_close(fac.logdet(), torch.linalg.slogdet(H)[1], rtol=1e-10, atol=1e-10)
    Z = torch.eye(T * n, dtype=F64).reshape(T, n, T * n)
    Y = fac.solve_sqrt_t(Z, columns=True).reshape(*batch, T * n, T * n)
    assert rel_err(Y @ Y.mT, torch.linalg.inv(H)) < 1e-9
    # broadcasting rhs batch against the factor, and one factor with many rhs (folded)
    if batch == (4,):
        b = torch.randn(3, 4, T, n, dtype=F64)
        xd = torch.linalg.solve(H, b.reshape(3, 4, T * n, 1)).reshape(b.shape)
        assert rel_err(fac.solve(b), xd) < 1e-10
    if batch == ():
        b = torch.randn(5, T, n, dtype=F64)
        xd = torch.linalg.solve(H, b.reshape(5, T * n, 1)).reshape(b.shape)
        assert rel_err(fac.solve(b), xd) < 1e-10


@pytest.mark.parametrize("T,n,p", [(5, 2, 1), (16, 3, 1), (9, 2, 2), (10, 1, 3), (6, 2, 0)])
def test_paths_ok_exact_on_indefinite(path, T, n, p):
    Hb = random_band((), T, p, n, seed=7 * T + p, margin=0.0)
    H = band_to_dense(Hb)
    lam = torch.linalg.eigvalsh(H)[0].item()
    eye = torch.eye(T * n, dtype=F64)
    cs = [lam * (1 - 1e-6), lam * (1 + 1e-6), 0.0, lam * 0.5, lam * 2.0, lam * (1 + 1e-3), lam + 1e6]
    Hs = torch.stack([H - c * eye for c in cs])
    Hbs = dense_to_band(Hs, n, p)
    expected = torch.linalg.eigvalsh(Hs)[:, 0] > 0
    fac = banded_cholesky(Hbs)
    assert fac.ok.tolist() == expected.tolist()
    b = torch.randn(len(cs), T, n, dtype=F64)
    x = fac.solve(b)
    assert bool(torch.isnan(x[~expected]).all()) and bool(torch.isfinite(x[expected]).all())
    xd = torch.linalg.solve(Hs[expected], b[expected].reshape(-1, T * n, 1)).reshape(-1, T, n)
    assert rel_err(x[expected], xd) < 1e-8
    assert bool(torch.isnan(fac.logdet()[~expected]).all())
    assert bool(torch.isfinite(fac.logdet()[expected]).all())
    with pytest.raises(NotPositiveDefiniteError, match=r"batch element \(1,\)"):
        banded_cholesky(Hbs, check=True)


def test_paths_agree_on_large_batch():
    Hb = random_band((300,), 20, 1, 3, seed=12)
    b = torch.randn(300, 20, 3, dtype=F64)
    out = {}
    for path in PATHS:
        with force_path(path):
            fac = banded_cholesky(Hb)
        out[path] = (fac.solve(b), fac.logdet(), fac.solve_sqrt_t(b))
    for path in ("cr", "seq"):
        # solve_sqrt_t depends on the elimination order: "cr" shares the odd-even one with "lapack"
        k = 3 if path == "cr" else 2
        for a, ref in zip(out[path][:k], out["lapack"][:k], strict=True):
            assert rel_err(a, ref) < 1e-12
    assert choose_path(3, 100, 1000) == "seq"
    assert choose_path(3, 10000, 1) == "cr"
    assert choose_path(3, 100, 1) == "lapack"
    assert choose_path(12, 100, 1000) == "lapack"


def test_force_path_is_scoped_and_validated(monkeypatch):
    # choose_path is consulted only where no path is forced, and the forced path ends with the block
    import tlfsd_torch.quadratic.solver.paths as paths

    calls = []
    monkeypatch.setattr(paths, "choose_path", lambda m, N, B: calls.append((m, N, B)) or "lapack")
    Hb = random_band((2,), 10, 1, 3, seed=3)
    with force_path("cr"):
        banded_cholesky(Hb)
        with force_path(None):
            banded_cholesky(Hb)
        banded_cholesky(Hb)
    banded_cholesky(Hb)
    assert calls == [(3, 10, 2), (3, 10, 2)]
    with pytest.raises(InputError, match="path must be one of"):
        with force_path("dense"):
            pass


@pytest.mark.parametrize("T,n,p", [(3, 2, 1), (5, 1, 2), (2, 2, 0)])
def test_paths_gradcheck(path, T, n, p):
    # "seq" works in place and falls back to "cr" when Hb needs a gradient
    Hb = random_band((), T, p, n, seed=11).requires_grad_(True)
    b = torch.randn(T, n, 2, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda A, y: banded_cholesky(A).solve(y), (Hb, b))
    assert torch.autograd.gradcheck(lambda A: banded_cholesky(A).logdet(), (Hb,))
    assert torch.autograd.gradcheck(lambda A, y: banded_cholesky(A).solve_sqrt_t(y), (Hb, b))
    # gradient with respect to the rhs only, through a factor made without autograd
    fac = banded_cholesky(Hb.detach())
    assert torch.autograd.gradcheck(lambda y: fac.solve(y), (b,))


def test_paths_gradients_finite_with_failed_elements(path):
    Hb = random_band((2,), 8, 1, 2, seed=5)
    H = band_to_dense(Hb)
    H[1] = H[1] - 1e3 * torch.eye(16, dtype=F64)
    Hb2 = dense_to_band(H, 2, 1).requires_grad_(True)
    fac = banded_cholesky(Hb2)
    assert fac.ok.tolist() == [True, False]
    x = fac.solve(torch.ones(2, 8, 2, dtype=F64))
    torch.where(fac.ok[:, None, None], x, 0.0).sum().backward()
    assert bool(torch.isfinite(Hb2.grad).all())
    assert bool((Hb2.grad[1] == 0).all())
