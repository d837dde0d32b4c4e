import numpy as np
import pytest
import torch
from scipy import integrate, stats

from torchrl_fpo.bo.kernels import HellingerKernel, hellinger_log_bc, hellinger_squared


def _h2_numeric_1d(m1, s1, m2, s2):
    f = lambda x: np.sqrt(stats.norm(m1, s1).pdf(x) * stats.norm(m2, s2).pdf(x))  # noqa: E731
    lo, hi = min(m1 - 12 * s1, m2 - 12 * s2), max(m1 + 12 * s1, m2 + 12 * s2)
    bc = integrate.quad(f, lo, hi, limit=400, epsabs=1e-13, points=[m1, m2])[0]
    return 1 - bc


@pytest.mark.parametrize(
    "m1,s1,m2,s2",
    [(0.0, 1.0, 0.0, 1.0), (0.0, 1.0, 1.5, 1.0), (0.3, 0.2, -0.1, 0.9), (5.0, 0.01, 5.001, 0.02), (0.0, 3.0, 4.0, 0.5)],
)
def test_h2_against_numerical_integration_1d(m1, s1, m2, s2):
    t = lambda v: torch.tensor([v], dtype=torch.float64)  # noqa: E731
    h2 = hellinger_squared(t(m1), t(s1), t(m2), t(s2)).item()
    assert h2 == pytest.approx(_h2_numeric_1d(m1, s1, m2, s2), abs=1e-9)


def test_h2_against_numerical_integration_2d_product():
    m1, s1, m2, s2 = [0.1, -0.4], [0.5, 1.2], [0.6, 0.2], [0.8, 0.7]
    p = stats.multivariate_normal(m1, np.diag(np.square(s1)))
    q = stats.multivariate_normal(m2, np.diag(np.square(s2)))
    bc = integrate.dblquad(lambda y, x: np.sqrt(p.pdf([x, y]) * q.pdf([x, y])), -8, 8, -8, 8, epsabs=1e-11)[0]
    t = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    joint = hellinger_squared(t(m1), t(s1), t(m2), t(s2)).item()
    assert joint == pytest.approx(1 - bc, abs=1e-7)
    # the joint H² is 1 − Π BC_k, not the sum of per-dimension H²
    per = hellinger_squared(t(m1), t(s1), t(m2), t(s2), per_dimension=True)
    assert joint == pytest.approx(1 - torch.prod(1 - per).item(), abs=1e-12)
    assert abs(joint - per.sum().item()) > 1e-3


def _random_fgp(n, d, seed):
    g = torch.Generator().manual_seed(seed)
    mu = torch.randn(n, d, generator=g, dtype=torch.float64)
    s = torch.exp(torch.randn(n, d, generator=g, dtype=torch.float64) * 0.5)
    return torch.cat([mu, s], -1)


@pytest.mark.parametrize("per_dimension", [False, True])
@pytest.mark.parametrize("d", [1, 5, 105])
def test_gram_is_psd_symmetric_unit_diagonal(d, per_dimension):
    k = HellingerKernel(d, per_dimension=per_dimension).double()
    with torch.no_grad():
        k.lengthscale = 0.3
    x = _random_fgp(40, d, seed=d)
    x = torch.cat([x, x[:3]])  # duplicates too
    K = k(x).to_dense().detach()
    assert torch.allclose(K, K.T, atol=1e-15)
    assert torch.allclose(K.diagonal(), torch.ones(43, dtype=torch.float64), atol=1e-14)
    assert torch.linalg.eigvalsh(K).min() >= -1e-9
    assert ((K >= 0) & (K <= 1 + 1e-12)).all()


def test_value_is_exp_minus_h2_over_ls2():
    k = HellingerKernel(2).double()
    with torch.no_grad():
        k.lengthscale = 0.7
    x1, x2 = _random_fgp(3, 2, 0), _random_fgp(4, 2, 1)
    h2 = hellinger_squared(x1[:, None, :2], x1[:, None, 2:], x2[None, :, :2], x2[None, :, 2:])
    assert torch.allclose(k(x1, x2).to_dense(), torch.exp(-h2 / 0.49))


@pytest.mark.parametrize("per_dimension", [False, True])
def test_batch_shapes_and_diag(per_dimension):
    k = HellingerKernel(3, per_dimension=per_dimension, batch_shape=torch.Size([2])).double()
    x1 = torch.stack([_random_fgp(5, 3, 0), _random_fgp(5, 3, 1)])
    x2 = torch.stack([_random_fgp(7, 3, 2), _random_fgp(7, 3, 3)])
    assert k(x1, x2).to_dense().shape == (2, 5, 7)
    full = k(x1, x1).to_dense()
    assert torch.allclose(k(x1, x1, diag=True), full.diagonal(dim1=-2, dim2=-1))
    x3 = _random_fgp(5, 3, 4)
    assert torch.allclose(k(x1, x3, diag=True), k(x1, x3.expand(2, 5, 6)).to_dense().diagonal(dim1=-2, dim2=-1))


def test_gradients_are_finite():
    k = HellingerKernel(4).double()
    x = _random_fgp(6, 4, 0).requires_grad_(True)
    K = k(x, _random_fgp(5, 4, 1)).to_dense()
    K.sum().backward()
    assert torch.isfinite(x.grad).all() and torch.isfinite(k.raw_lengthscale.grad).all()
    # identical inputs (H² = 0) and tiny scales stay finite too
    y = torch.cat([torch.zeros(2, 4), torch.full((2, 4), 1e-6)], -1).double().requires_grad_(True)
    k(y).to_dense().sum().backward()
    assert torch.isfinite(y.grad).all()


def test_active_dims_and_errors():
    k = HellingerKernel(1, active_dims=[2, 3]).double()
    x = torch.tensor([[9.0, 9.0, 0.0, 1.0], [-9.0, 3.0, 0.0, 1.0]], dtype=torch.float64)
    assert torch.allclose(k(x).to_dense(), torch.ones(2, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="2 columns"):
        HellingerKernel(1)(torch.ones(3, 3, dtype=torch.float64)).to_dense()
    with pytest.raises(ValueError, match="fingerprint_dim"):
        HellingerKernel(0)


@pytest.mark.parametrize("grad", [False, True])
def test_joint_h2_is_one_minus_the_product_of_per_dimension_coefficients(grad):
    x1, x2 = _random_fgp(6, 5, 7), _random_fgp(4, 5, 8)
    x1.requires_grad_(grad)
    args = (x1[:, None, :5], x1[:, None, 5:], x2[None, :, :5], x2[None, :, 5:])
    reference = 1.0 - torch.exp(hellinger_log_bc(*args)).prod(-1)  # the kernel's formula, term by term
    h2 = hellinger_squared(*args)
    assert torch.allclose(h2, reference, atol=1e-12)
    if grad:
        (g,) = torch.autograd.grad(h2.sum(), x1)
        (g_ref,) = torch.autograd.grad(reference.sum(), x1)
        assert torch.allclose(g, g_ref, atol=1e-10)


def test_pairwise_h2_is_reused_only_for_the_same_inputs():
    k = HellingerKernel(3).double()
    x = _random_fgp(8, 3, 0)
    first = k(x).to_dense()
    cached = k._h2_cache[2]
    with torch.no_grad():
        k.lengthscale = 2.0  # ℓ changes what the kernel returns, not the cached H²
    again = k(x.clone()).to_dense()
    assert k._h2_cache[2] is cached
    h2 = hellinger_squared(x[:, None, :3], x[:, None, 3:], x[None, :, :3], x[None, :, 3:])
    assert torch.allclose(again, torch.exp(-h2 / 4.0)) and not torch.allclose(first, again)
    x3 = x.clone()
    x3[0, 0] += 0.5  # one changed value: recomputed
    h2_new = hellinger_squared(x3[:, None, :3], x3[:, None, 3:], x3[None, :, :3], x3[None, :, 3:])
    assert torch.allclose(k(x3).to_dense(), torch.exp(-h2_new / 4.0))
    assert k._h2_cache[2] is not cached
    # an input that needs a gradient is neither cached nor served from the cache
    xg = x3.clone().requires_grad_(True)
    k(xg, x3).to_dense().sum().backward()
    assert xg.grad is not None and torch.isfinite(xg.grad).all() and xg.grad.abs().sum() > 0
    assert not k._h2_cache[0].requires_grad


@pytest.mark.parametrize("per_dimension", [False, True])
def test_pairwise_h2_extends_a_cache_of_leading_rows(per_dimension):
    x = _random_fgp(12, 3, 5)
    old = HellingerKernel(3, per_dimension=per_dimension).double()
    old(x[:9]).to_dense()  # the previous model's data: the first 9 rows
    new = HellingerKernel(3, per_dimension=per_dimension).double()
    new.inherit_cache(old)
    fresh = HellingerKernel(3, per_dimension=per_dimension).double()
    assert torch.allclose(new(x).to_dense(), fresh(x).to_dense(), atol=1e-14)
    assert new._h2_cache[2].shape[:2] == (12, 12)
    assert torch.allclose(new(x, x[:5]).to_dense(), fresh(x, x[:5]).to_dense(), atol=1e-14)  # a prefix both ways
    other = x.clone()
    other[3, 1] += 1.0  # a changed leading row is not a prefix: recomputed
    assert torch.allclose(new(other).to_dense(), fresh(other).to_dense(), atol=1e-14)
    with pytest.raises(TypeError, match="HellingerKernel"):
        new.inherit_cache(object())


def test_test_versus_train_blocks_do_not_evict_the_training_h2():
    k = HellingerKernel(2).double()
    train, test = _random_fgp(10, 2, 0), _random_fgp(3, 2, 1)
    k(train).to_dense()
    kept = k._h2_cache[2]
    k(test, train).to_dense()
    k(test.unsqueeze(-2), train.expand(3, 10, 4)).to_dense()  # a batch of single test points, as optimize_acqf sends
    k(test.unsqueeze(-2)).to_dense()  # and their test-test blocks
    k(test).to_dense()  # the candidates as one set against themselves (a symmetric block, smaller than the kept one)
    assert k._h2_cache[2] is kept


def test_a_block_repeated_over_the_batch_is_computed_once_and_equals_the_full_computation():
    k = HellingerKernel(2).double()
    with torch.no_grad():
        k.lengthscale = 1.0
    train, test = _random_fgp(10, 2, 0), _random_fgp(1, 2, 1)
    x1, x2 = test.expand(5, 1, 4).clone(), train.expand(5, 10, 4).clone()  # the raw samples' shapes
    h2 = hellinger_squared(x1[..., None, :2], x1[..., None, 2:], x2[..., None, :, :2], x2[..., None, :, 2:])
    out = k(x1, x2).to_dense()
    assert out.shape == (5, 1, 10) and torch.allclose(out, torch.exp(-h2))
    # inputs of different batch ranks, several test rows
    y1, y2 = _random_fgp(2, 2, 3).expand(3, 2, 4).clone(), train.expand(2, 3, 10, 4).clone()
    g = hellinger_squared(y1[..., None, :2], y1[..., None, 2:], y2[..., None, :, :2], y2[..., None, :, 2:])
    assert torch.allclose(k(y1, y2).to_dense(), torch.exp(-g))
    x1[2, 0, 0] += 1.0  # entries differ: the general path
    h2 = hellinger_squared(x1[..., None, :2], x1[..., None, 2:], x2[..., None, :, :2], x2[..., None, :, 2:])
    assert torch.allclose(k(x1, x2).to_dense(), torch.exp(-h2))


@pytest.mark.parametrize("per_dimension", [False, True])
def test_rows_of_one_fingerprint_are_computed_once_and_equal_the_full_computation(per_dimension):
    """A proposal's candidates share the fixed context, so all test rows carry one fingerprint."""
    k = HellingerKernel(3, per_dimension=per_dimension).double()
    with torch.no_grad():
        k.lengthscale = torch.full_like(k.lengthscale, 0.7)
    train, one = _random_fgp(12, 3, 0), _random_fgp(1, 3, 1)
    test = one.expand(6, 6).clone()
    ls2 = k.lengthscale.square().detach()

    def direct(a, b):
        h2 = hellinger_squared(a[:, None, :3], a[:, None, 3:], b[None, :, :3], b[None, :, 3:], per_dimension)
        return torch.exp(-(h2 / ls2.unsqueeze(-2)).sum(-1)) if per_dimension else torch.exp(-h2 / ls2)

    with torch.no_grad():
        assert torch.allclose(k(test, train).to_dense(), direct(test, train), rtol=0, atol=1e-15)
        test[4, 0] += 0.5  # one row differs: the general path, still the same numbers
        assert torch.allclose(k(test, train).to_dense(), direct(test, train), rtol=0, atol=1e-15)
    grad_in = one.expand(4, 6).clone().requires_grad_(True)  # with a gradient asked for, every row computes its own
    k(grad_in, train).to_dense().sum().backward()
    assert torch.allclose(grad_in.grad, grad_in.grad[:1].expand(4, 6))
