"""torchrl_fpo.quadrature: the G7–K15 rules, adaptive Gauss–Kronrod, the tensor-product rule and randomised
QMC, against Legendre's nodes, polynomials integrated by hand and scipy's quad (no envs)."""

import math

import numpy as np
import pytest
import torch
from scipy import integrate

from torchrl_fpo.quadrature import (
    adaptive_gauss_kronrod,
    gauss_kronrod_15,
    replicate_interval,
    sobol_rule,
    tensor_product_rule,
)


def test_gauss_nodes_are_gauss_legendre():
    nodes, kw, gw = gauss_kronrod_15()
    x, w = np.polynomial.legendre.leggauss(7)
    mask = gw != 0
    assert mask.sum() == 7
    assert np.allclose(nodes[mask].numpy(), x, atol=1e-14)
    assert np.allclose(gw[mask].numpy(), w, atol=1e-14)
    assert kw.sum().item() == pytest.approx(2.0, abs=1e-14)


@pytest.mark.parametrize("k", range(0, 25))
def test_kronrod_exact_to_degree_22(k):
    nodes, kw, gw = gauss_kronrod_15()
    exact = (1 - (-1) ** (k + 1)) / (k + 1)  # ∫_{-1}^{1} x^k
    err = abs(float((kw * nodes**k).sum()) - exact)
    if k <= 22 or k % 2 == 1:  # odd powers vanish by symmetry
        assert err < 1e-13
    else:
        assert err > 1e-10  # degree 24 (error 5.7e-9): no further, the rule is what it claims
    g_err = abs(float((gw * nodes**k).sum()) - exact)
    assert (g_err < 1e-13) == (k <= 13 or k % 2 == 1)


@pytest.mark.parametrize(
    "fn,a,b",
    [
        (lambda x: np.exp(-3 * x) * np.sin(7 * x), 0.0, 2.0),
        (lambda x: np.abs(x - 0.3) ** 0.5, 0.0, 1.0),
        (lambda x: 1.0 / (1.0 + 25 * x**2), -1.0, 1.0),
    ],
)
def test_adaptive_gauss_kronrod_against_scipy_without_any_env(fn, a, b):
    exact, _ = integrate.quad(fn, a, b, limit=200, epsabs=1e-13)
    seen = []

    def f(x):
        seen.append(x.numel())
        return torch.as_tensor(fn(x.numpy()))

    q = adaptive_gauss_kronrod(f, a, b, max_nodes=255)
    assert abs(q.value - exact) <= max(q.error, 1e-12)  # the estimate bounds the true error
    assert abs(q.value - exact) < 1e-4
    assert seen == [15] + [30] * (q.calls - 1) and sum(seen) <= 255
    assert len(q.intervals) == q.calls and q.nodes.numel() == 15 * len(q.intervals)  # each bisection: one more
    lefts = [lo for lo, _ in q.intervals]
    assert lefts == sorted(lefts) and q.intervals[0][0] == a and q.intervals[-1][1] == b
    # tol stops early; max_nodes=15 is one interval
    assert adaptive_gauss_kronrod(f, a, b, max_nodes=255, tol=1e-2).calls <= q.calls
    assert adaptive_gauss_kronrod(f, a, b, max_nodes=15).calls == 1


def test_adaptive_gauss_kronrod_bad_arguments():
    with pytest.raises(ValueError, match="a < b"):
        adaptive_gauss_kronrod(torch.sin, 1.0, 0.0)
    with pytest.raises(ValueError, match="max_nodes must be 15"):
        adaptive_gauss_kronrod(torch.sin, 0.0, 1.0, max_nodes=30)
    with pytest.raises(ValueError, match="tol must be"):
        adaptive_gauss_kronrod(torch.sin, 0.0, 1.0, tol=-1.0)


def _box_monomial(powers, bounds):
    """∫ over the box of Π x_i^{k_i}, by hand: Π (hi^{k+1} − lo^{k+1}) / (k + 1)."""
    return math.prod((hi ** (k + 1) - lo ** (k + 1)) / (k + 1) for k, (lo, hi) in zip(powers, bounds))


@pytest.mark.parametrize("powers", [(0, 0), (3, 5), (13, 2), (22, 1), (4, 13, 7)])
def test_tensor_product_rule_integrates_monomials(powers):
    bounds = [(-0.5, 1.5), (0.2, 0.9), (1.0, 3.0)][: len(powers)]
    x, wk, wg = tensor_product_rule(bounds)
    assert x.shape == (15 ** len(powers), len(powers)) and wk.shape == wg.shape == (15 ** len(powers),)
    assert bool(((x >= torch.tensor([b[0] for b in bounds])) & (x <= torch.tensor([b[1] for b in bounds]))).all())
    f = torch.stack([x[:, i] ** k for i, k in enumerate(powers)]).prod(0)
    exact = _box_monomial(powers, bounds)
    assert float((wk * f).sum()) == pytest.approx(exact, rel=1e-12, abs=1e-12)  # Kronrod: degree <= 22 each
    gauss = float((wg * f).sum())
    assert (abs(gauss - exact) < 1e-11 * max(1.0, abs(exact))) == (max(powers) <= 13)  # Gauss: <= 13 each
    assert int((wg != 0).sum()) == 7 ** len(powers)


def test_tensor_product_rule_against_scipy_on_a_smooth_integrand():
    x, wk, wg = tensor_product_rule([(0.0, 1.0), (-1.0, 2.0)])
    f = lambda u, v: np.exp(-u * v) * np.cos(u + v)  # noqa: E731
    exact, _ = integrate.dblquad(lambda v, u: f(u, v), 0.0, 1.0, -1.0, 2.0, epsabs=1e-13)
    k = float((wk * torch.as_tensor(f(x[:, 0].numpy(), x[:, 1].numpy()))).sum())
    g = float((wg * torch.as_tensor(f(x[:, 0].numpy(), x[:, 1].numpy()))).sum())
    assert k == pytest.approx(exact, abs=1e-10) and abs(k - g) >= abs(k - exact)  # the estimate bounds the error


def test_sobol_rule_replicates_are_unbiased_estimates_of_the_integral():
    lo, hi = torch.tensor([0.0, -1.0, 0.5], dtype=torch.float64), torch.tensor([1.0, 1.0, 2.0], dtype=torch.float64)
    x, w = sobol_rule(lo, hi, 256, 4, seed=7)
    assert x.shape == (1024, 3) and w == pytest.approx(3.0 / 256)  # vol = 1 · 2 · 1.5
    assert bool(((x >= lo) & (x <= hi)).all())
    assert not torch.equal(x[:256], x[256:512])  # each replicate scrambled apart
    assert torch.equal(x, sobol_rule(lo, hi, 256, 4, seed=7)[0])  # a deterministic function of its seed
    f = x[:, 0] ** 2 * torch.exp(x[:, 1]) * x[:, 2]  # ∫ = (1/3) · (e − 1/e) · (2² − 0.5²) / 2
    exact = (1 / 3) * (math.e - 1 / math.e) * (4.0 - 0.25) / 2
    per_rep = (w * f).reshape(4, 256).sum(1)
    assert torch.allclose(per_rep, torch.full((4,), exact, dtype=torch.float64), rtol=5e-3)
    value, half = replicate_interval(per_rep)
    assert abs(value - exact) <= max(half, 1e-6) and half < 5e-3 * exact


def test_replicate_interval_is_the_student_t_interval():
    est = torch.tensor([1.0, 2.0, 4.0], dtype=torch.float64)
    mean, half = replicate_interval(est, level=0.9)
    s = float(np.std([1.0, 2.0, 4.0], ddof=1))
    assert mean == pytest.approx(7 / 3)
    assert half == pytest.approx(2.919985580355516 * s / math.sqrt(3), rel=1e-9)  # t_{0.95, 2}, from tables


def test_rules_refuse_bad_arguments():
    with pytest.raises(ValueError, match="bounds must name"):
        tensor_product_rule([])
    one = torch.ones(1, dtype=torch.float64)
    with pytest.raises(ValueError, match="hi > lo"):
        sobol_rule(one, one, 8, 2, 0)
    with pytest.raises(ValueError, match="points must be"):
        sobol_rule(0 * one, one, 0, 2, 0)
    with pytest.raises(ValueError, match="replicates must be"):
        sobol_rule(0 * one, one, 8, True, 0)
    with pytest.raises(ValueError, match="at least two"):
        replicate_interval(torch.ones(1))
