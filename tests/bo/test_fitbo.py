import itertools
import math

import numpy as np
import pytest
import torch
from scipy import integrate, stats

from torchrl_fpo.bo.fitbo import (
    FITBO,
    FITBOPriors,
    FITBOSampler,
    FITBOSamples,
    KernelFamily,
    ard_rbf_family,
    build_g_model,
    elliptical_slice_step,
    fitbo_information,
    linearised_log_likelihood,
    log_orthant_probability,
    mixture_moments,
    sign_sum_log_likelihood,
    warped_log_likelihood,
)


def _mixture_entropy(m, v):
    m, s = np.asarray(m), np.sqrt(np.asarray(v))
    pdf = lambda x: np.mean(stats.norm(m, s).pdf(x))  # noqa: E731
    f = lambda x: -pdf(x) * np.log(pdf(x)) if pdf(x) > 0 else 0.0  # noqa: E731
    lo, hi = (m - 12 * s).min(), (m + 12 * s).max()
    return integrate.quad(f, lo, hi, limit=500, points=list(m))[0]


@pytest.mark.parametrize("seed", range(5))
def test_moment_matched_entropy_bounds_the_mixture_entropy(seed):
    g = torch.Generator().manual_seed(seed)
    M = 4
    m = torch.randn(M, generator=g, dtype=torch.float64) * 2
    v = torch.exp(torch.randn(M, generator=g, dtype=torch.float64))
    _, V = mixture_moments(m, v)
    h_mm = 0.5 * math.log(2 * math.pi * math.e * float(V))
    h_mix = _mixture_entropy(m.numpy(), v.numpy())
    assert h_mm >= h_mix - 1e-8
    # and α is the moment-matched entropy minus the mean per-sample entropy
    h_each = 0.5 * torch.log(2 * math.pi * math.e * v)
    assert float(fitbo_information(m, v)) == pytest.approx(h_mm - float(h_each.mean()), abs=1e-12)


def test_m1_is_exact_and_gives_zero():
    m, v = torch.tensor([0.7], dtype=torch.float64), torch.tensor([0.3], dtype=torch.float64)
    _, V = mixture_moments(m, v)
    assert float(V) == pytest.approx(0.3)
    assert 0.5 * math.log(2 * math.pi * math.e * 0.3) == pytest.approx(_mixture_entropy([0.7], [0.3]), abs=1e-8)
    assert float(fitbo_information(m, v)) == pytest.approx(0.0, abs=1e-15)


def test_information_is_nonnegative_and_grows_with_disagreement():
    g = torch.Generator().manual_seed(0)
    v = torch.exp(torch.randn(1000, 8, generator=g, dtype=torch.float64))
    m = torch.randn(1000, 8, generator=g, dtype=torch.float64)
    assert (fitbo_information(m, v) >= -1e-12).all()
    same = torch.zeros(8, dtype=torch.float64)
    ones = torch.ones(8, dtype=torch.float64)
    spread = [
        fitbo_information(same + s * torch.linspace(-1, 1, 8, dtype=torch.float64), ones).item()
        for s in (0.0, 0.5, 1.0, 2.0)
    ]
    assert spread[0] == pytest.approx(0.0, abs=1e-12) and spread == sorted(spread) and spread[-1] > spread[1]


def test_ess_recovers_a_conjugate_gaussian_posterior():
    """Prior N(0, 4), likelihood of y = 1.5 with noise var 1 on each of 2 dims: posterior N(1.2, 0.8)."""
    mean, std = torch.zeros(2, dtype=torch.float64), torch.full((2,), 2.0, dtype=torch.float64)
    log_lik = lambda z: -0.5 * ((z - 1.5) ** 2).sum(-1)  # noqa: E731
    g = torch.Generator().manual_seed(0)
    x = torch.zeros(400, 2, dtype=torch.float64)
    ll = log_lik(x)
    draws = []
    for i in range(300):
        x, ll = elliptical_slice_step(x, mean, std, log_lik, ll, g)
        if i >= 50:
            draws.append(x.clone())
    d = torch.cat(draws)
    assert torch.allclose(d.mean(0), torch.tensor([1.2, 1.2], dtype=torch.float64), atol=0.03)
    assert torch.allclose(d.var(0), torch.tensor([0.8, 0.8], dtype=torch.float64), atol=0.05)


def test_ess_evaluates_only_the_chains_still_searching():
    """Finished chains are not re-evaluated, and the draws match evaluating every chain every round."""
    mean, std = torch.zeros(2, dtype=torch.float64), torch.full((2,), 2.0, dtype=torch.float64)
    sizes = []

    def log_lik(z):
        sizes.append(z.shape[0])
        return -0.5 * (((z - 1.5) / 0.3) ** 2).sum(-1)  # a narrow likelihood: chains need several shrinks

    x = torch.zeros(50, 2, dtype=torch.float64)
    x1, ll1 = elliptical_slice_step(x, mean, std, log_lik, log_lik(x), torch.Generator().manual_seed(1))
    rounds = sizes[1:]
    assert rounds[0] == 50 and all(a >= b for a, b in zip(rounds, rounds[1:])) and rounds[-1] < 50

    # reference: the same update written per chain, every chain evaluated in every round
    g = torch.Generator().manual_seed(1)
    cur = log_lik(x)
    nu = std * torch.randn(50, 2, generator=g, dtype=torch.float64)
    thr = cur + torch.log(torch.rand(50, generator=g, dtype=torch.float64))
    phi = torch.rand(50, generator=g, dtype=torch.float64) * 2 * math.pi
    lo, hi = phi - 2 * math.pi, phi.clone()
    out, done = x.clone(), torch.zeros(50, dtype=torch.bool)
    while not done.all():
        prop = x * torch.cos(phi)[:, None] + nu * torch.sin(phi)[:, None]
        ok = ~done & (log_lik(prop) > thr)
        out[ok], done = prop[ok], done | ok
        hi, lo = torch.where(~done & (phi > 0), phi, hi), torch.where(~done & (phi <= 0), phi, lo)
        phi = torch.where(done, phi, lo + (hi - lo) * torch.rand(50, generator=g, dtype=torch.float64))
    assert torch.equal(x1, out) and torch.equal(ll1, log_lik(out))


def _toy(n=10, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 1, generator=g, dtype=torch.float64)
    y = torch.sin(6 * X).squeeze(-1) + 0.5 * X.squeeze(-1)
    return X, (y - y.mean()) / y.std()


def test_linearised_likelihood_matches_a_direct_computation():
    X, y = _toy(6)
    fam = ard_rbf_family(1)
    z = torch.tensor([[math.log(0.25), math.log(1.3), math.log(2e-3), math.log(0.7)]], dtype=torch.float64)
    ll = linearised_log_likelihood(z, fam.distances(X), y)
    ls, os, nz, xi = 0.25, 1.3, 2e-3, 0.7
    K = os * torch.exp(-0.5 * (X - X.T) ** 2 / ls**2)
    eta = y.max() + xi
    gv = torch.sqrt(2 * (eta - y))
    m_g = K @ torch.linalg.solve(K + nz * torch.eye(6, dtype=torch.float64), gv)
    C = torch.diag(m_g) @ K @ torch.diag(m_g) + nz * torch.eye(6, dtype=torch.float64)
    ref = torch.distributions.MultivariateNormal(eta - 0.5 * m_g**2, C).log_prob(y)
    assert float(ll) == pytest.approx(float(ref), rel=1e-8)


def _orthant_closed_form(S):
    """log P(g > 0), g ~ N(0, S), for n = 2 and 3 (Sheppard's formula and its three-dimensional analogue)."""
    d = S.diagonal().sqrt()
    R = S / d[:, None] / d[None, :]
    if S.shape[0] == 2:
        return math.log(0.25 + math.asin(R[0, 1]) / (2 * math.pi))
    return math.log(1 / 8 + (math.asin(R[0, 1]) + math.asin(R[0, 2]) + math.asin(R[1, 2])) / (4 * math.pi))


@pytest.mark.parametrize("n", [2, 3])
def test_orthant_probability_matches_closed_forms(n):
    g = torch.Generator().manual_seed(n)
    for _ in range(5):
        A = torch.randn(n, n, generator=g, dtype=torch.float64)
        S = A @ A.T + 0.1 * torch.eye(n, dtype=torch.float64)
        est = log_orthant_probability(torch.linalg.cholesky(S)).item()
        assert est == pytest.approx(_orthant_closed_form(S), abs=0.01)


def test_orthant_probability_limits_and_monte_carlo():
    n = 8
    x = torch.linspace(0, 1, n, dtype=torch.float64)
    eye = torch.eye(n, dtype=torch.float64)
    assert log_orthant_probability(eye.unsqueeze(0)).item() == pytest.approx(-n * math.log(2), abs=1e-9)
    for ls in (0.1, 0.3, 1.0, 3.0):
        K = torch.exp(-0.5 * (x[:, None] - x[None]) ** 2 / ls**2) + 1e-3 * eye
        est = log_orthant_probability(torch.linalg.cholesky(K)).item()
        samples = torch.distributions.MultivariateNormal(torch.zeros(n, dtype=torch.float64), K).sample((400_000,))
        mc = math.log((samples > 0).all(-1).double().mean().item())
        assert est == pytest.approx(mc, abs=0.05), ls
    # deterministic: the same factor gives the same number (a slice sampler's likelihood must be a function)
    L = torch.linalg.cholesky(K).expand(3, n, n)
    assert torch.equal(log_orthant_probability(L), log_orthant_probability(L.clone()))


def _ghk_in_torch(L, num_points=1024, seed=0):
    """The GHK estimator written out in torch, loop over dimensions as the estimator's docstring states it."""
    from torchrl_fpo.bo.fitbo.likelihoods import orthant_points

    n = L.shape[-1]
    w = orthant_points(n, num_points, seed)
    u = torch.zeros(*L.shape[:-2], num_points, n, dtype=L.dtype)
    log_p = torch.zeros(*L.shape[:-2], num_points, dtype=L.dtype)
    for i in range(n):
        a = -(u[..., :i] @ L[..., i, :i].unsqueeze(-1)).squeeze(-1) / L[..., i, i, None]
        log_tail = torch.special.log_ndtr(-a)
        log_p += log_tail
        u[..., i] = -torch.special.ndtri(((1 - w[:, i]) * log_tail.exp()).clamp_min(1e-300))
    return torch.logsumexp(log_p, -1) - math.log(num_points)


def _genz_order_by_swaps(K: torch.Tensor) -> tuple[list[int], list[float]]:
    """Genz's ordering for P(g > 0), g ~ N(0, K), written out with explicit row and column swaps and a Cholesky
    column per step: at each step the remaining variable with the smallest P(g_j > 0 | those before, at their
    truncated means) goes next. Also the margin of each step's choice (second smallest log-probability minus the
    smallest; 0 where nothing remained to choose from)."""
    S, n = K.clone(), K.shape[0]
    perm, C, y = list(range(n)), torch.zeros(n, n, dtype=K.dtype), torch.zeros(n, dtype=K.dtype)
    margins = []
    for i in range(n):
        m = C[i:, :i] @ y[:i]
        sd = (S.diagonal()[i:] - (C[i:, :i] ** 2).sum(1)).clamp_min(1e-300).sqrt()
        log_p = torch.special.log_ndtr(m / sd)
        j = i + int(log_p.argmin())
        margins.append(float(log_p.sort().values[1] - log_p.min()) if log_p.numel() > 1 else math.inf)
        S[[i, j]], C[[i, j]] = S[[j, i]], C[[j, i]]
        S[:, [i, j]] = S[:, [j, i]]
        perm[i], perm[j] = perm[j], perm[i]
        C[i, i] = (S[i, i] - (C[i, :i] ** 2).sum()).clamp_min(1e-300).sqrt()
        C[i + 1 :, i] = (S[i + 1 :, i] - C[i + 1 :, :i] @ C[i, :i]) / C[i, i]
        a = -(C[i, :i] @ y[:i]) / C[i, i]
        y[i] = torch.exp(-0.5 * a * a - torch.special.log_ndtr(-a)) / math.sqrt(2 * math.pi)
    return perm, margins


@pytest.mark.parametrize("n", [1, 5, 40])
def test_orthant_probability_is_the_ghk_estimator_in_genz_order_computed_in_torch(n):
    """Genz's order equals the one written out another way (swaps, a Cholesky column per step) where no two
    variables tie, the factor is the Cholesky of the covariance in that order, and the estimator equals GHK written
    out in torch on that factor, for any batch shape."""
    from torchrl_fpo.bo.fitbo.likelihoods import genz_cholesky

    g = torch.Generator().manual_seed(n)
    x = torch.rand(n, 2, generator=g, dtype=torch.float64)
    d2 = ((x[:, None] - x[None]) ** 2).sum(-1)
    ls = torch.tensor([0.02, 0.3, 3.0], dtype=torch.float64)
    K = torch.exp(-0.5 * d2 / ls[:, None, None] ** 2) + 1e-4 * torch.eye(n, dtype=torch.float64)
    order, Lp = genz_cholesky(K)
    for k in range(3):  # the same choices up to the first near-tie, which two roundings may break apart
        perm, margins = _genz_order_by_swaps(K[k])
        ours = order[k].tolist()
        first = next((i for i in range(n) if ours[i] != perm[i]), n)
        assert first == n or margins[first] < 1e-9, (k, first, margins[first])  # they part only at a near-tie
    for k in range(3):
        assert torch.allclose(Lp[k] @ Lp[k].T, K[k][order[k]][:, order[k]], rtol=0, atol=1e-10)
    L = torch.linalg.cholesky(K).reshape(3, 1, n, n).expand(3, 2, n, n)  # batch shape (3, 2) kept
    est = log_orthant_probability(L)
    assert est.shape == (3, 2) and est.dtype == torch.float64
    assert torch.allclose(est, _ghk_in_torch(Lp).unsqueeze(1).expand(3, 2), rtol=0, atol=1e-8)
    # the natural order is GHK on L itself; another seed scrambles other points
    assert torch.allclose(
        log_orthant_probability(L[:, 0], num_points=256, order="natural"),
        _ghk_in_torch(torch.linalg.cholesky(K), num_points=256),
        rtol=0,
        atol=1e-8,
    )
    assert torch.allclose(
        log_orthant_probability(L[:, 0], num_points=256, seed=3),
        _ghk_in_torch(Lp, num_points=256, seed=3),
        rtol=0,
        atol=1e-8,
    )
    if n > 1:
        assert not torch.equal(
            log_orthant_probability(L[:, 0], num_points=256, seed=3), log_orthant_probability(L[:, 0], num_points=256)
        )
    # a strongly negative correlation puts later dimensions deep in the tail; still finite and equal
    S = torch.tensor([[1.0, -0.999], [-0.999, 1.0]], dtype=torch.float64)
    _, Ls = genz_cholesky(S.unsqueeze(0))
    assert torch.isfinite(log_orthant_probability(torch.linalg.cholesky(S).unsqueeze(0))).all()
    assert torch.allclose(
        log_orthant_probability(torch.linalg.cholesky(S).unsqueeze(0)), _ghk_in_torch(Ls), rtol=0, atol=1e-10
    )


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"order": "random"}, "order must be one of"),
        ({"num_points": 0}, "num_points must be a positive int"),
        ({"num_points": 10.0}, "num_points must be a positive int"),
    ],
)
def test_the_orthant_estimator_names_a_bad_option(kwargs, message):
    with pytest.raises(ValueError, match=message):
        log_orthant_probability(torch.eye(3, dtype=torch.float64).unsqueeze(0), **kwargs)


def test_the_orthant_estimate_is_accurate_at_the_short_lengthscales_the_sampler_visits():
    """At n = 100 on a squared-exponential kernel over [0, 1]: within 0.2 nats of Monte Carlo (2·10⁶ draws) where
    the probability is large enough for it, and of the same estimator at 16,384 points elsewhere. In natural
    order 256 points were several nats low at lengthscales 0.03–0.08."""
    xs = torch.linspace(0, 1, 100, dtype=torch.float64)
    for ls, reference in ((0.02, "ghk"), (0.03, "ghk"), (0.05, "ghk"), (0.1, "mc"), (0.3, "mc")):
        K = torch.exp(-0.5 * (xs[:, None] - xs[None]) ** 2 / ls**2) + 1e-3 * torch.eye(100, dtype=torch.float64)
        L = torch.linalg.cholesky(K).unsqueeze(0)
        est = log_orthant_probability(L).item()
        if reference == "mc":
            g = torch.Generator().manual_seed(0)
            hits = sum(
                int(((L[0] @ torch.randn(100, 500_000, generator=g, dtype=torch.float64)) > 0).all(0).sum())
                for _ in range(4)
            )
            ref = math.log(hits / 2_000_000)
        else:
            ref = log_orthant_probability(L, num_points=16384).item()  # reordered GHK: converged well before
        assert abs(est - ref) <= 0.2, (ls, est, ref)


def _warped_z():
    return torch.tensor(
        [
            [math.log(0.2), math.log(1.5), math.log(2e-3), math.log(0.4)],
            [math.log(0.5), math.log(0.3), math.log(1e-2), math.log(1.1)],
        ],
        dtype=torch.float64,
    )


def _direct_gram_and_g(X, y, z):
    """K + σ_n²·I of a 1-D squared exponential and g = √(2(η − y)), written out from one row of log-hyperparameters."""
    ls, os, nz, xi = z.exp()
    K = os * torch.exp(-0.5 * (X - X.T) ** 2 / ls**2) + nz * torch.eye(X.shape[0], dtype=torch.float64)
    return K, torch.sqrt(2 * (y.max() + xi - y))


def test_warped_likelihood_matches_a_direct_computation():
    X, y = _toy(8)
    fam = ard_rbf_family(1)
    z = _warped_z()
    ll = warped_log_likelihood(z, fam.distances(X), y)
    for j in range(2):
        K, g = _direct_gram_and_g(X, y, z[j])
        direct = (
            torch.distributions.MultivariateNormal(torch.zeros(8, dtype=torch.float64), K).log_prob(g)
            - torch.log(g).sum()
            - log_orthant_probability(torch.linalg.cholesky(K)).item()
        )
        assert ll[j].item() == pytest.approx(direct.item(), rel=1e-10)


def test_sign_sum_likelihood_matches_a_loop_over_patterns():
    X, y = _toy(5)
    fam = ard_rbf_family(1)
    z = _warped_z()
    ll = sign_sum_log_likelihood(z, fam.distances(X), y)
    for j in range(2):
        K, g = _direct_gram_and_g(X, y, z[j])
        mvn = torch.distributions.MultivariateNormal(torch.zeros(5, dtype=torch.float64), K)
        total = sum(
            math.exp(mvn.log_prob(g * torch.tensor(s, dtype=torch.float64)).item())
            for s in itertools.product((1.0, -1.0), repeat=5)
        )
        assert ll[j].item() == pytest.approx(math.log(total) - torch.log(g).sum().item(), rel=1e-10)
    with pytest.raises(ValueError, match="n must be <= 16"):
        sign_sum_log_likelihood(z, torch.zeros(1, 17, 17, dtype=torch.float64), torch.zeros(17, dtype=torch.float64))


def test_warped_likelihood_against_the_brute_force_sign_sum():
    """n = 8: the orthant-normalised likelihood equals the either-sign model's (summed over the 2⁸ sign
    patterns) for independent and for fully correlated values; the positive root alone, unnormalised
    (the score before), is off by the orthant's log-probability there: n·log 2 and log 2 nats."""
    X, y = _toy(8)
    D = ard_rbf_family(1).distances(X)
    for ls, orthant in ((0.003, -8 * math.log(2)), (30.0, -math.log(2))):
        z = torch.tensor([[math.log(ls), 0.0, math.log(1e-3), math.log(0.5)]], dtype=torch.float64)
        ref = sign_sum_log_likelihood(z, D, y).item()
        assert warped_log_likelihood(z, D, y).item() == pytest.approx(ref, abs=0.05)
        K = KernelFamily.gram(D, z[:, :1].exp(), z[:, 1].exp()) + 1e-3 * torch.eye(8, dtype=torch.float64)
        log_p = log_orthant_probability(torch.linalg.cholesky(K)).item()
        assert log_p == pytest.approx(orthant, abs=0.05)
        assert warped_log_likelihood(z, D, y).item() + log_p - ref == pytest.approx(orthant, abs=0.05)


def test_warped_likelihood_is_a_density_in_y():
    """One observation: ∫ exp(ll) dy over y < η is 1 (the orthant g > 0 holds half of g's mass: normalised)."""
    z = torch.tensor([[0.0, math.log(1.3), math.log(1e-2), 0.0]], dtype=torch.float64)  # ℓ, σ², σ_n², log ξ
    D = torch.zeros(1, 1, 1, dtype=torch.float64)
    y_max = 0.7  # η = y_max + ξ only depends on the largest observation: hold it at the observed y itself

    def density(y):  # the single observation is its own y_max, so parameterise by η directly
        eta = y_max + 1.0
        g2 = 2 * (eta - y)
        var = 1.3 + 1e-2
        return 2 * math.exp(-0.5 * g2 / var) / math.sqrt(2 * math.pi * var) / math.sqrt(g2)

    total = integrate.quad(density, -np.inf, y_max + 1.0, limit=200)[0]
    assert total == pytest.approx(1.0, rel=1e-6)
    # and the implementation agrees with this density at the data (y = y_max, η = y_max + ξ, ξ = 1)
    ll = warped_log_likelihood(z, D, torch.tensor([y_max], dtype=torch.float64))
    assert ll.item() == pytest.approx(math.log(density(y_max)), rel=1e-10)


def test_warped_likelihood_is_a_density_in_two_correlated_observations():
    """n = 2 with correlation: the normalised density integrates to 1 over y < η (numerically)."""
    rho_var, var = 0.8, 1.0 + 1e-2
    S = torch.tensor([[var, rho_var], [rho_var, var]], dtype=torch.float64)
    log_p = log_orthant_probability(torch.linalg.cholesky(S)).item()
    mvn = torch.distributions.MultivariateNormal(torch.zeros(2, dtype=torch.float64), S)
    eta = 1.0

    def density(y2, y1):
        g = torch.tensor([math.sqrt(2 * (eta - y1)), math.sqrt(2 * (eta - y2))], dtype=torch.float64)
        return math.exp(mvn.log_prob(g).item() - math.log(g[0] * g[1]) - log_p)

    total = integrate.dblquad(density, -12.0, eta, -12.0, eta, epsabs=1e-6)[0]
    assert total == pytest.approx(1.0, abs=0.01)


def test_sampler_likelihood_choice():
    X, y = _toy(10)
    fam = ard_rbf_family(1)
    lin = FITBOSampler(fam, 4, burn_in=40, likelihood="linearised", seed=0).sample(X, y)
    warp = FITBOSampler(fam, 4, burn_in=40, likelihood="warped", seed=0).sample(X, y)
    assert not torch.equal(lin.flat(), warp.flat())
    default = FITBOSampler(fam, 4, burn_in=40, seed=0)
    assert default.likelihood == "warped" and torch.equal(default.sample(X, y).flat(), warp.flat())
    with pytest.raises(ValueError, match="likelihood"):
        FITBOSampler(fam, 4, likelihood="exact")


def test_warped_moments_match_a_direct_computation():
    X, y = _toy(8)
    fam = ard_rbf_family(1)
    smp = FITBOSamples(
        torch.tensor([[math.log(0.2)], [math.log(0.4)]], dtype=torch.float64),
        torch.tensor([0.1, -0.2], dtype=torch.float64),
        torch.log(torch.tensor([1e-3, 5e-3])).double(),
        torch.log(torch.tensor([0.5, 1.5])).double(),
    )
    model, eta, noise = build_g_model(X, y, smp, fam)
    xq = torch.tensor([[[0.33]], [[0.9]]], dtype=torch.float64)
    for ref_var in (False, True):
        m, v = FITBO(model, eta, noise, reference_variance=ref_var).moments(xq)
        j = 1
        ls, os, nz = 0.4, math.exp(-0.2), 5e-3
        k = lambda a, b: os * torch.exp(-0.5 * (a - b.T) ** 2 / ls**2)  # noqa: E731
        e = float(y.max()) + 1.5
        gv = torch.sqrt(2 * (e - y))
        A = k(X, X) + nz * torch.eye(8, dtype=torch.float64)
        xs = xq.reshape(-1, 1)
        ks = k(xs, X)
        m_g = ks @ torch.linalg.solve(A, gv)
        v_g = os - (ks @ torch.linalg.solve(A, ks.T)).diagonal() + (nz if ref_var else 0.0)
        assert torch.allclose(m[:, j], e - 0.5 * m_g**2, rtol=1e-6)
        assert torch.allclose(v[:, j], m_g**2 * v_g + nz, rtol=1e-5)


def test_acquisition_shapes_and_sign():
    X, y = _toy(10)
    fam = ard_rbf_family(1)
    smp = FITBOSampler(fam, 6, burn_in=30, seed=0).sample(X, y)
    acq = FITBO(*build_g_model(X, y, smp, fam))
    assert acq(torch.rand(5, 1, 1, dtype=torch.float64)).shape == (5,)
    assert acq(torch.rand(3, 4, 1, 1, dtype=torch.float64)).shape == (3, 4)
    assert acq(torch.rand(1, 1, dtype=torch.float64)).shape == (1,)  # a t-batch is added to a lone `q x d`
    vals = acq(torch.linspace(0, 1, 101, dtype=torch.float64).reshape(-1, 1, 1))
    assert (vals >= -1e-10).all()
    with pytest.raises(ValueError, match="batch shape"):
        FITBO(acq.model, acq.eta[:2], acq.noise[:2])


@pytest.mark.parametrize("reference_variance", [False, True])
def test_batched_moments_equal_point_by_point_posteriors(reference_variance):
    """Evaluating all t-batch points as one joint batch gives each point's own marginal (values and gradients)."""
    X, y = _toy(12)
    X = torch.cat([X, torch.rand(12, 1, generator=torch.Generator().manual_seed(1), dtype=torch.float64)], -1)
    fam = ard_rbf_family(2)
    acq = FITBO(
        *build_g_model(X, y, FITBOSampler(fam, 5, burn_in=30, seed=0).sample(X, y), fam),
        reference_variance=reference_variance,
    )
    Xt = torch.rand(3, 4, 1, 2, generator=torch.Generator().manual_seed(2), dtype=torch.float64, requires_grad=True)
    m, v = acq.moments(Xt)
    assert m.shape == v.shape == (3, 4, 5)
    for i in range(3):
        for j in range(4):
            post = acq.model.posterior(Xt[i, j].detach(), observation_noise=reference_variance)  # 5 x 1 x 1
            m_g, v_g = post.mean.reshape(5), post.variance.reshape(5)
            assert torch.allclose(m[i, j], acq.eta - 0.5 * m_g**2, atol=1e-10)
            assert torch.allclose(v[i, j], m_g**2 * v_g + acq.noise, atol=1e-10)
    (g_joint,) = torch.autograd.grad(acq(Xt).sum(), Xt)
    g_point = torch.stack([_point_grad(acq, Xt[i, j].detach()) for i in range(3) for j in range(4)])
    assert torch.allclose(g_joint.reshape(12, 1, 2), g_point, atol=1e-8)


def _point_grad(acq, x):
    x = x.clone().requires_grad_()
    return torch.autograd.grad(acq(x).sum(), x)[0]


def test_sampler_is_seeded_warm_started_and_refits_xi():
    X, y = _toy(10)
    fam = ard_rbf_family(1)
    a = FITBOSampler(fam, 4, burn_in=20, warm_burn_in=3, seed=1)
    b = FITBOSampler(fam, 4, burn_in=20, warm_burn_in=3, seed=1)
    sa, sb = a.sample(X, y), b.sample(X, y)
    assert torch.equal(sa.flat(), sb.flat())
    assert a.priors.log_xi_mean == pytest.approx(float(sa.log_xi.mean()))
    state = a.state.clone()
    a.sample(X, y)
    assert a.calls == 2 and not torch.equal(a.state, state)  # continued, not restarted
    with pytest.raises(ValueError, match="num_samples"):
        FITBOSampler(fam, 0)


@pytest.mark.parametrize("per_dimension", [False, True])
def test_precomputed_gram_equals_the_gpytorch_kernel(per_dimension):
    from torchrl_fpo.bo.fitbo import fpo_kernel_family
    from torchrl_fpo.bo.model import FPOInputs

    layout = FPOInputs(psi_dim=2, fingerprint_dim=2)
    g = torch.Generator().manual_seed(0)
    X = torch.cat(
        [
            torch.rand(9, 3, generator=g, dtype=torch.float64),
            torch.randn(9, 2, generator=g, dtype=torch.float64),
            0.2 + torch.rand(9, 2, generator=g, dtype=torch.float64),
        ],
        -1,
    )
    for fam in (fpo_kernel_family(layout, per_dimension), ard_rbf_family(7)):
        M = 3
        ls = 0.2 + torch.rand(M, fam.num_lengthscales, generator=g, dtype=torch.float64)
        os = 0.5 + torch.rand(M, generator=g, dtype=torch.float64)
        k = fam.build(M).double()
        fam.assign(k, ls, os)
        with torch.no_grad():
            ref = k(X).to_dense()
        assert torch.allclose(fam.gram(fam.distances(X), ls, os), ref, atol=1e-12)


def test_priors_layout():
    mean, var = FITBOPriors().mean_and_var(2)
    assert torch.allclose(mean, torch.tensor([math.log(0.3)] * 2 + [0.0, math.log(1e-3), 0.0], dtype=torch.float64))
    assert torch.allclose(var, torch.tensor([3.0, 3.0, 3.0, 0.1, 0.1], dtype=torch.float64))


def test_sampler_uses_the_most_recent_points_only():
    X, y = _toy(30)
    fam = ard_rbf_family(1)
    seen = []
    orig = fam.distances
    fam.distances = lambda Z: seen.append(Z.clone()) or orig(Z)
    FITBOSampler(fam, 2, burn_in=2, max_points=12, seed=0).sample(X, y)
    assert torch.equal(seen[0], X[-12:])
    with pytest.raises(ValueError, match="max_points"):
        FITBOSampler(fam, 2, max_points=1)
