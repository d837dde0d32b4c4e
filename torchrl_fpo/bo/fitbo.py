"""FITBO (Ru, McLeod, Granziol & Osborne, ICML 2018) for maximisation, on BoTorch.

Model: ``f(x) = η − ½·g(x)²`` with ``g ~ GP(0, k)`` and ``η = y_max + ξ``, ``ξ > 0``
the unknown global maximum. M joint samples of (kernel hyperparameters,
noise, ξ) are drawn from their posterior by elliptical slice sampling on the
logs, under log-normal priors and the linearised likelihood

    y ~ N(η − ½·m_g², diag(m_g)·K·diag(m_g) + σ_n²·I),   m_g = K (K + σ_n² I)⁻¹ g,  g = √(2(η − y)).

For each sample j, a GP on g (one member of a batched ``SingleTaskGP``) gives
``m_gj, v_gj`` at x, hence ``m_j = η_j − ½·m_gj²`` and ``v_j = m_gj²·v_gj + σ²_n,j``.
The acquisition is the moment-matched mixture's information gain

    α(x) = ½·log V − (1/2M)·Σ_j log v_j,   V = (1/M)·Σ_j (v_j + m_j²) − m̄²,

which is ≥ 0 (Jensen: V ≥ mean v_j ≥ exp(mean log v_j)) and grows where the samples disagree.

Everything works on standardised outputs (the priors assume them) and on the
inputs as the kernel sees them (the caller normalises, e.g. by an input transform).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable

import torch
from botorch.acquisition import AcquisitionFunction
from botorch.models import SingleTaskGP
from botorch.models.transforms.input import InputTransform
from botorch.utils.transforms import t_batch_mode_transform
from gpytorch.kernels import Kernel, RBFKernel, ScaleKernel
from gpytorch.likelihoods import GaussianLikelihood
from gpytorch.constraints import GreaterThan

from torchrl_fpo.bo.kernels import HellingerKernel, hellinger_squared
from torchrl_fpo.bo.model import FPOInputs, check_max_points

__all__ = [
    "FITBOPriors", "FITBOSamples", "KernelFamily", "ard_rbf_family", "fpo_kernel_family",
    "elliptical_slice_step", "FITBOSampler", "linearised_log_likelihood", "warped_log_likelihood",
    "log_orthant_probability", "sign_sum_log_likelihood", "mixture_moments",
    "fitbo_information", "build_g_model", "FITBO",
]


# -- priors and samples -------------------------------------------------------------------
@dataclass
class FITBOPriors:
    """Gaussian priors on the log-hyperparameters (means and variances).

    ``log ℓ ~ N(log 0.3, 3)`` for every lengthscale, ``log σ² ~ N(0, 3)``,
    ``log σ_n² ~ N(log 1e-3, 0.1)``, ``log ξ ~ N(μ_ξ, s_ξ²)`` with (μ_ξ, s_ξ)
    refitted to the samples after each round (:meth:`refit_xi`).
    """

    log_ls_mean: float = math.log(0.3)
    log_ls_var: float = 3.0
    log_outputscale_mean: float = 0.0
    log_outputscale_var: float = 3.0
    log_noise_mean: float = math.log(1e-3)
    log_noise_var: float = 0.1
    log_xi_mean: float = 0.0
    log_xi_var: float = 0.1

    def mean_and_var(self, num_ls: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``num_ls + 3`` prior means and variances, in the order [log ℓ…, log σ², log σ_n², log ξ]."""
        mean = [self.log_ls_mean] * num_ls + [self.log_outputscale_mean, self.log_noise_mean, self.log_xi_mean]
        var = [self.log_ls_var] * num_ls + [self.log_outputscale_var, self.log_noise_var, self.log_xi_var]
        return torch.tensor(mean, dtype=torch.float64), torch.tensor(var, dtype=torch.float64)

    def refit_xi(self, log_xi: torch.Tensor, min_var: float = 1e-4) -> "FITBOPriors":
        """A copy with (μ_ξ, s_ξ²) set to the mean and variance of the sampled log ξ.

        The samples already carry the likelihood, so each refit counts it once
        more and the prior drifts even on unchanged data (the linearised
        likelihood favours small ξ). Measured on 30 fixed cliff-shaped points,
        60 calls (M = 20, 10 warm steps): with the sample variance (this) the
        median ξ goes 0.58 → 0.37 while the prior narrows and freezes it;
        flooring the variance at its initial 0.1 gives 0.16; the reference's
        ``normfit`` standard deviation in the variance slot gives 0.02 (η
        pinned at y_max). The variance is the most stable, so it stays.
        """
        var = float(log_xi.var()) if log_xi.numel() > 1 else self.log_xi_var
        return replace(self, log_xi_mean=float(log_xi.mean()), log_xi_var=max(var, min_var))


@dataclass
class FITBOSamples:
    """M joint posterior samples, all ``M`` (or ``M x L``) float64 tensors, as logs."""

    log_lengthscales: torch.Tensor
    log_outputscale: torch.Tensor
    log_noise: torch.Tensor
    log_xi: torch.Tensor

    @classmethod
    def from_flat(cls, z: torch.Tensor) -> "FITBOSamples":
        return cls(z[:, :-3], z[:, -3], z[:, -2], z[:, -1])

    def flat(self) -> torch.Tensor:
        return torch.cat([self.log_lengthscales, self.log_outputscale[:, None], self.log_noise[:, None],
                          self.log_xi[:, None]], -1)

    @property
    def num_samples(self) -> int:
        return self.log_xi.shape[0]


# -- kernel families ----------------------------------------------------------------------
@dataclass
class KernelFamily:
    """A kernel of the form ``k(x, x') = σ²·exp(−Σ_l D_l(x, x') / ℓ_l²)``, for M hyperparameter samples.

    The ``D_l`` do not depend on the hyperparameters, so the sampler computes
    them once per call (:attr:`distances`) and every likelihood evaluation is a
    single ``exp`` (:meth:`gram`); the acquisition uses the equivalent GPyTorch
    kernel (:attr:`build`, :attr:`assign`), which also gives cross-covariances.

    Attributes:
        num_lengthscales: L, the number of sampled lengthscales.
        build: ``build(M) -> Kernel`` with ``batch_shape = [M]`` (a ``ScaleKernel``).
        assign: ``assign(kernel, lengthscales (M x L), outputscale (M))`` sets them in place.
        distances: ``distances(X) -> D``, an ``L x n x n`` tensor for inputs ``n x d``.
    """

    num_lengthscales: int
    build: Callable[[int], Kernel]
    assign: Callable[[Kernel, torch.Tensor, torch.Tensor], None] = field(repr=False)
    distances: Callable[[torch.Tensor], torch.Tensor] = field(repr=False, default=None)

    @staticmethod
    def gram(D: torch.Tensor, lengthscales: torch.Tensor, outputscale: torch.Tensor) -> torch.Tensor:
        """``M x n x n`` Gram matrices from ``D`` (``L x n x n``), lengthscales ``M x L``, outputscales ``M``."""
        K = torch.einsum("lij,ml->mij", D, lengthscales.pow(-2)).neg_().exp_()  # in place: one M x n x n buffer
        return K.mul_(outputscale[:, None, None])


def _half_sq_dists(X: torch.Tensor) -> torch.Tensor:
    """``d x n x n``: ½·(x_ik − x_jk)² per column k (the squared-exponential's terms)."""
    diff = X.T.unsqueeze(-1) - X.T.unsqueeze(-2)
    return 0.5 * diff**2


def ard_rbf_family(dim: int) -> KernelFamily:
    """σ²·SE-ARD on ``dim`` inputs (the reference code's kernel)."""

    def build(M):
        return ScaleKernel(RBFKernel(ard_num_dims=dim, batch_shape=torch.Size([M])), batch_shape=torch.Size([M]))

    def assign(k, ls, os):
        k.base_kernel.lengthscale = ls.unsqueeze(-2)
        k.outputscale = os

    return KernelFamily(dim, build, assign, _half_sq_dists)


def fpo_kernel_family(layout: FPOInputs, per_dimension: bool = False) -> KernelFamily:
    """The FPO kernel σ²·k_ψ·k_n·k_fp with batch shape M: ψ lengthscales, then n, then fingerprint."""
    fp_ls = layout.fingerprint_dim if per_dimension else 1
    L = layout.psi_dim + 1 + fp_ls

    def build(M):
        b = torch.Size([M])
        prod = (RBFKernel(ard_num_dims=layout.psi_dim, active_dims=layout.psi_cols, batch_shape=b)
                * RBFKernel(active_dims=[layout.iteration_col], batch_shape=b)
                * HellingerKernel(layout.fingerprint_dim, per_dimension=per_dimension,
                                  active_dims=layout.fingerprint_cols, batch_shape=b))
        return ScaleKernel(prod, batch_shape=b)

    def assign(k, ls, os):
        k_psi, k_n, k_fp = k.base_kernel.kernels
        p = layout.psi_dim
        k_psi.lengthscale = ls[:, :p].unsqueeze(-2)
        k_n.lengthscale = ls[:, p : p + 1].unsqueeze(-2)
        k_fp.lengthscale = ls[:, p + 1 :].unsqueeze(-2)
        k.outputscale = os

    def distances(X):
        fp = X[:, layout.fingerprint_cols]
        d = layout.fingerprint_dim
        mu, sd = fp[:, :d], fp[:, d:]
        h2 = hellinger_squared(mu[:, None], sd[:, None], mu[None], sd[None], per_dimension)  # n x n (x d)
        h2 = h2.permute(2, 0, 1) if per_dimension else h2.unsqueeze(0)
        return torch.cat([_half_sq_dists(X[:, layout.psi_cols]), _half_sq_dists(X[:, [layout.iteration_col]]), h2])

    return KernelFamily(L, build, assign, distances)


# -- the linearised likelihood and elliptical slice sampling ------------------------------------
def linearised_log_likelihood(z: torch.Tensor, D: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """log N(y; η − ½·m_g², diag(m_g)·K·diag(m_g) + σ_n²·I) for each of the M rows of ``z``.

    Args:
        z: A ``M x (L + 3)`` tensor of log-hyperparameters [log ℓ…, log σ², log σ_n², log ξ].
        D: The ``L x n x n`` kernel distances of the inputs (``KernelFamily.distances``).
        y: A ``n`` tensor of standardised outputs.

    Returns:
        A ``M`` tensor (−inf where a Cholesky factorisation fails).
    """
    s = FITBOSamples.from_flat(z)
    K = KernelFamily.gram(D, s.log_lengthscales.exp(), s.log_outputscale.exp())  # M x n x n
    noise = s.log_noise.exp()[:, None]
    eta = y.max() + s.log_xi.exp()[:, None]  # M x 1
    g = torch.sqrt(2.0 * (eta - y))  # M x n
    A = K.clone()
    A.diagonal(dim1=-2, dim2=-1).add_(noise)  # K + σ_n²·I
    L_a, info_a = torch.linalg.cholesky_ex(A)
    m_g = (K @ torch.cholesky_solve(g.unsqueeze(-1), L_a)).squeeze(-1)
    C = K.mul_(m_g.unsqueeze(-1)).mul_(m_g.unsqueeze(-2))  # diag(m_g)·K·diag(m_g), reusing K's buffer
    C.diagonal(dim1=-2, dim2=-1).add_(noise)
    L_c, info_c = torch.linalg.cholesky_ex(C)
    return _gaussian_log_density(L_c, y - (eta - 0.5 * m_g**2), (info_a != 0) | (info_c != 0))


def _gaussian_log_density(L: torch.Tensor, r: torch.Tensor, failed: torch.Tensor) -> torch.Tensor:
    """log N(r; 0, L·Lᵀ) per batch row (``L``: ``M x n x n``, ``r``: ``M x n``); −inf where ``failed`` or not finite."""
    alpha = torch.linalg.solve_triangular(L, r.unsqueeze(-1), upper=False).squeeze(-1)
    ll = -0.5 * (alpha**2).sum(-1) - torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1) \
        - 0.5 * r.shape[-1] * math.log(2 * math.pi)
    return torch.where(failed | ~torch.isfinite(ll), torch.full_like(ll, -math.inf), ll)


_SOBOL: dict[tuple[int, int], torch.Tensor] = {}


def _orthant_points(n: int, num_points: int) -> torch.Tensor:
    """``num_points x n`` scrambled Sobol points in (0, 1), fixed per (n, num_points) (a deterministic rule)."""
    key = (n, num_points)
    if key not in _SOBOL:
        pts = torch.quasirandom.SobolEngine(n, scramble=True, seed=0).draw(num_points, dtype=torch.float64)
        _SOBOL[key] = pts.clamp(1e-12, 1 - 1e-12)
    return _SOBOL[key]


def log_orthant_probability(L: torch.Tensor, num_points: int = 256) -> torch.Tensor:
    """log P(g > 0) for g ~ N(0, L·Lᵀ), by the GHK (Geweke–Hajivassiliou–Keane) estimator on fixed QMC points.

    With g = L·u, u ~ N(0, I), the event g > 0 is, dimension by dimension,
    u_i > a_i = −(Σ_{j<i} L_ij·u_j) / L_ii. GHK draws each u_i from N(0, 1)
    truncated to that set (by inverting Φ at a point of a scrambled Sobol
    sequence) and averages Π_i P(u_i > a_i) over the points:
    ``P ≈ (1/N)·Σ_k Π_i Φ(−a_i^(k))``. The points are fixed, so the result is a
    deterministic function of L (as a slice sampler needs). Measured against
    closed forms (n = 2, 3), Monte Carlo (n ≤ 30) and 8192 points (n = 100) on
    squared-exponential kernels, the error with 256 points is within ~0.05 nats
    for n ≤ 8 and up to ~0.4 nats at n = 100 (tests, and the module's README entry).

    Args:
        L: A ``batch x n x n`` lower Cholesky factor.
        num_points: N, the QMC points.

    Returns:
        A ``batch`` tensor.
    """
    n = L.shape[-1]
    w = _orthant_points(n, num_points).to(L.dtype)
    batch = L.shape[:-2]
    u = torch.zeros(*batch, num_points, n, dtype=L.dtype)
    log_p = torch.zeros(*batch, num_points, dtype=L.dtype)
    diag = L.diagonal(dim1=-2, dim2=-1)
    for i in range(n):
        a = -(u[..., :i] @ L[..., i, :i].unsqueeze(-1)).squeeze(-1) / diag[..., i, None]
        log_tail = torch.special.log_ndtr(-a)  # log P(u_i > a_i)
        log_p += log_tail
        # u_i ~ N(0, 1) truncated to (a_i, ∞): Φ⁻¹(Φ(a) + w·Φ(−a)) = −Φ⁻¹((1 − w)·Φ(−a))
        u[..., i] = -torch.special.ndtri(((1 - w[:, i]) * log_tail.exp()).clamp_min(1e-300))
    return torch.logsumexp(log_p, -1) - math.log(num_points)


def _warped_gram_and_g(z: torch.Tensor, D: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """K + σ_n²·I (``M x n x n``) and g = √(2(η − y)) (``M x n``) for each row of log-hyperparameters."""
    s = FITBOSamples.from_flat(z)
    K = KernelFamily.gram(D, s.log_lengthscales.exp(), s.log_outputscale.exp())  # M x n x n
    K.diagonal(dim1=-2, dim2=-1).add_(s.log_noise.exp()[:, None])
    eta = y.max() + s.log_xi.exp()[:, None]
    return K, torch.sqrt(2.0 * (eta - y))


def warped_log_likelihood(z: torch.Tensor, D: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The log-likelihood of y under the warped model with g > 0:
    log N(g; 0, K + σ_n²·I) − Σ_i log g_i − log P(g > 0).

    The model: g ~ N(0, K + σ_n²·I) (a GP observed with noise) restricted to the
    positive orthant, and y = η − ½·g², one-to-one there, so the density of y is
    that of g times the Jacobian |dg/dy| = 1/g, divided by the orthant's
    probability, which depends on the kernel (from 2⁻ⁿ for independent values to
    ½ for fully correlated ones) and so must be kept: without it the likelihood
    favours long lengthscales by up to n·log 2 − log 2 nats. The orthant
    probability is the GHK estimate of :func:`log_orthant_probability`.

    This is not the model that lets g take either sign (whose density sums
    N(s ⊙ g; 0, K + σ_n²·I) over the 2ⁿ sign patterns s, intractable beyond
    small n): the two agree for independent and for fully correlated values and
    differ in between (measured by brute force over the 2ⁿ patterns at n = 8: see
    the tests). Unlike :func:`linearised_log_likelihood`, whose mean η − ½·m_g²
    is fitted to the same data it scores (so it cannot tell a vanishing output
    scale from a good one), this penalises a kernel that cannot produce the g values.
    Same arguments and return as :func:`linearised_log_likelihood`.
    """
    K, g = _warped_gram_and_g(z, D, y)
    L, info = torch.linalg.cholesky_ex(K)
    failed = info != 0
    L_safe = torch.where(failed[:, None, None], torch.eye(L.shape[-1], dtype=L.dtype), L)
    return (_gaussian_log_density(L, g, failed) - torch.log(g).sum(-1)  # the Jacobian |dg/dy| = 1/g
            - log_orthant_probability(L_safe))


def sign_sum_log_likelihood(z: torch.Tensor, D: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The warped model with g of either sign, by brute force over the 2ⁿ sign patterns (small n only):
    log Σ_s N(s ⊙ g; 0, K + σ_n²·I) − Σ_i log g_i. A reference for :func:`warped_log_likelihood`."""
    n = y.numel()
    if n > 16:
        raise ValueError(f"sign_sum_log_likelihood enumerates 2^n sign patterns: n must be <= 16, got {n}")
    K, g = _warped_gram_and_g(z, D, y)
    bits = (torch.arange(2**n)[:, None] >> torch.arange(n)) & 1
    signs = (1 - 2 * bits).to(g.dtype)  # 2^n x n
    L, info = torch.linalg.cholesky_ex(K)
    alpha = torch.linalg.solve_triangular(L.unsqueeze(1), (signs * g.unsqueeze(1)).unsqueeze(-1),
                                          upper=False).squeeze(-1)  # M x 2^n x n
    log_norm = -torch.log(L.diagonal(dim1=-2, dim2=-1)).sum(-1) - 0.5 * n * math.log(2 * math.pi)
    ll = torch.logsumexp(-0.5 * (alpha**2).sum(-1), -1) + log_norm - torch.log(g).sum(-1)
    return torch.where((info != 0) | ~torch.isfinite(ll), torch.full_like(ll, -math.inf), ll)


LIKELIHOODS = {"linearised": linearised_log_likelihood, "warped": warped_log_likelihood}


def elliptical_slice_step(x: torch.Tensor, prior_mean: torch.Tensor, prior_std: torch.Tensor,
                          log_lik: Callable[[torch.Tensor], torch.Tensor], cur_ll: torch.Tensor,
                          generator: torch.Generator, max_shrinks: int = 100) -> tuple[torch.Tensor, torch.Tensor]:
    """One elliptical slice sampling update (Murray, Adams & MacKay 2010) of M independent chains.

    The prior is ``N(prior_mean, diag(prior_std²))``; ``log_lik`` maps ``K x D`` to ``K`` for any K ≤ M.
    All chains shrink their angle brackets together (vectorised), and each
    round evaluates the likelihood only for the chains still searching (the
    random draws are made for all M, so the result does not depend on which
    chains finished first); a chain that has not found an acceptable point
    after ``max_shrinks`` keeps its state.

    Returns:
        ``(x_new, ll_new)``.
    """
    M, D = x.shape
    nu = prior_std * torch.randn(M, D, generator=generator, dtype=x.dtype)
    log_u = torch.log(torch.rand(M, generator=generator, dtype=x.dtype))
    threshold = cur_ll + log_u
    phi = torch.rand(M, generator=generator, dtype=x.dtype) * 2 * math.pi
    lo, hi = phi - 2 * math.pi, phi.clone()
    x0 = x - prior_mean
    done = torch.zeros(M, dtype=torch.bool)
    x_new, ll_new = x.clone(), cur_ll.clone()
    for _ in range(max_shrinks):
        prop = prior_mean + x0 * torch.cos(phi)[:, None] + nu * torch.sin(phi)[:, None]
        searching = ~done
        ll = torch.full_like(cur_ll, -math.inf)
        ll[searching] = log_lik(prop[searching])
        accept = searching & (ll > threshold)
        x_new[accept], ll_new[accept] = prop[accept], ll[accept]
        done |= accept
        if done.all():
            break
        shrink_hi = ~done & (phi > 0)
        shrink_lo = ~done & (phi <= 0)
        hi = torch.where(shrink_hi, phi, hi)
        lo = torch.where(shrink_lo, phi, lo)
        phi = torch.where(done, phi, lo + (hi - lo) * torch.rand(M, generator=generator, dtype=x.dtype))
    return x_new, ll_new


class FITBOSampler:
    """Draws M joint samples by M elliptical-slice chains, warm-started across calls.

    The first call starts every chain at the prior mean and runs ``burn_in``
    steps (the reference uses 300); later calls continue from the previous
    states with ``warm_burn_in`` steps. Each likelihood evaluation factorises
    M ``n x n`` matrices twice, so the hyperparameters are sampled on the most
    recent ``max_points`` observations only (subset of data; BOSchedule builds
    the g-GPs on the same window): the cost per call is bounded as the data
    grow. After each call the prior on log ξ is refitted to the samples
    (:meth:`FITBOPriors.refit_xi`).

    Args:
        family: The kernel family (the number of lengthscales).
        num_samples: M.
        burn_in, warm_burn_in: Steps of the first and of later calls.
        max_points: Observations the likelihood uses (the most recent ones); ``None``: all.
        likelihood: ``"linearised"`` (the default) or ``"warped"``
            (:func:`warped_log_likelihood`; see the README's FITBO benchmark for why).
        priors: The log-hyperparameter priors.
        seed: Seeds the chains.
    """

    def __init__(self, family: KernelFamily, num_samples: int = 20, *, burn_in: int = 300, warm_burn_in: int = 10,
                 max_points: int | None = 100, likelihood: str = "linearised", priors: FITBOPriors | None = None,
                 seed: int = 0):
        if not isinstance(num_samples, int) or num_samples < 1:
            raise ValueError(f"num_samples must be a positive int, got {num_samples!r}")
        if burn_in < 1 or warm_burn_in < 1:
            raise ValueError(f"burn_in and warm_burn_in must be >= 1, got {burn_in}, {warm_burn_in}")
        self.family = family
        self.M = num_samples
        check_max_points("max_points", max_points)
        self.burn_in, self.warm_burn_in, self.max_points = burn_in, warm_burn_in, max_points
        if likelihood not in LIKELIHOODS:
            raise ValueError(f"likelihood must be one of {sorted(LIKELIHOODS)}, got {likelihood!r}")
        self.likelihood = likelihood
        self.priors = priors if priors is not None else FITBOPriors()
        self.generator = torch.Generator().manual_seed(int(seed))
        self.state: torch.Tensor | None = None
        self.calls = 0

    def sample(self, X: torch.Tensor, y: torch.Tensor) -> FITBOSamples:
        """Samples given inputs ``X`` (``n x d``, kernel space) and standardised outputs ``y`` (``n``)."""
        X, y = X.to(torch.float64), y.to(torch.float64).reshape(-1)
        if self.max_points is not None and y.numel() > self.max_points:
            X, y = X[-self.max_points :], y[-self.max_points :]
        mean, var = self.priors.mean_and_var(self.family.num_lengthscales)
        std = var.sqrt()
        steps = self.burn_in if self.state is None else self.warm_burn_in
        x = mean.expand(self.M, -1).clone() if self.state is None else self.state.clone()

        D = self.family.distances(X)

        log_lik_fn = LIKELIHOODS[self.likelihood]

        def log_lik(z):
            return log_lik_fn(z, D, y)

        ll = log_lik(x)
        if not torch.isfinite(ll).all():  # e.g. a warm state that no longer fits: restart those chains
            x[~torch.isfinite(ll)] = mean
            ll = log_lik(x)
        for _ in range(steps):
            x, ll = elliptical_slice_step(x, mean, std, log_lik, ll, self.generator)
        self.state = x
        self.calls += 1
        samples = FITBOSamples.from_flat(x)
        self.priors = self.priors.refit_xi(samples.log_xi)
        return samples


# -- the acquisition ------------------------------------------------------------------------
def mixture_moments(m: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and variance of the equal-weight Gaussian mixture Σ_j N(m_j, v_j)/M over the last dim."""
    mbar = m.mean(-1)
    V = (v + m**2).mean(-1) - mbar**2
    return mbar, V


def fitbo_information(m: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """α = ½·log V − (1/2M)·Σ_j log v_j: the moment-matched mixture entropy minus the mean
    per-sample entropy (the 2πe constants cancel). ``m``, ``v``: ``... x M``."""
    _, V = mixture_moments(m, v)
    return 0.5 * torch.log(V) - 0.5 * torch.log(v).mean(-1)


def build_g_model(X: torch.Tensor, y: torch.Tensor, samples: FITBOSamples, family: KernelFamily,
                  input_transform: InputTransform | None = None) -> tuple[SingleTaskGP, torch.Tensor, torch.Tensor]:
    """The batch of M GPs on ``g_j = √(2(η_j − y))``, hyperparameters fixed to the samples.

    Args:
        X: A ``n x d`` tensor of raw inputs (``input_transform`` maps them to kernel space).
        y: A ``n`` tensor of standardised outputs.

    Returns:
        ``(model, eta, noise)``: a ``SingleTaskGP`` with batch shape ``[M]``, and the
        ``M`` tensors η_j and σ²_n,j.
    """
    M = samples.num_samples
    X, y = X.to(torch.float64), y.to(torch.float64).reshape(-1)
    eta = y.max() + samples.log_xi.exp()
    noise = samples.log_noise.exp()
    g = torch.sqrt(2.0 * (eta[:, None] - y[None, :])).unsqueeze(-1)  # M x n x 1
    kernel = family.build(M).to(torch.float64)
    family.assign(kernel, samples.log_lengthscales.exp(), samples.log_outputscale.exp())
    likelihood = GaussianLikelihood(batch_shape=torch.Size([M]), noise_constraint=GreaterThan(1e-12))
    likelihood.noise = noise.unsqueeze(-1)
    model = SingleTaskGP(X.expand(M, *X.shape), g, likelihood=likelihood, covar_module=kernel,
                         outcome_transform=None, input_transform=input_transform).to(torch.float64)
    model.mean_module.constant.data.zero_()  # g ~ GP(0, k)
    model.eval()
    return model, eta, noise


class FITBO(AcquisitionFunction):
    r"""The FITBO acquisition (moment-matched mixture form), for maximisation.

    ``α(x) = ½·log V(x) − (1/2M)·Σ_j log v_j(x)`` with, for sample j,
    ``m_j = η_j − ½·m_gj(x)²`` and ``v_j = m_gj(x)²·v_gj(x) + σ²_n,j``.

    Args:
        model: The batch of M g-GPs from :func:`build_g_model` (batch shape ``[M]``).
        eta: A ``M`` tensor of η_j (standardised units).
        noise: A ``M`` tensor of σ²_n,j.
        reference_variance: Use the reference code's variant, in which ``v_gj``
            is the noisy predictive variance of g (the noise counted inside v_g as well).

    Shapes: ``X``: ``batch x 1 x d`` → ``batch``.
    """

    def __init__(self, model: SingleTaskGP, eta: torch.Tensor, noise: torch.Tensor, reference_variance: bool = False):
        super().__init__(model=model)
        if eta.shape != noise.shape or eta.ndim != 1:
            raise ValueError(f"eta and noise must be two M tensors, got {tuple(eta.shape)} and {tuple(noise.shape)}")
        if model.batch_shape != eta.shape:
            raise ValueError(f"model must have batch shape {tuple(eta.shape)} (one GP per sample), "
                             f"got {tuple(model.batch_shape)}")
        self.register_buffer("eta", eta.to(torch.float64))
        self.register_buffer("noise", noise.to(torch.float64))
        self.reference_variance = reference_variance

    def moments(self, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-sample ``m_j``, ``v_j`` at ``X`` (``batch x 1 x d``) as two ``batch x M`` tensors.

        All the points go to the M GPs as one ``M x B x d`` batch and only the
        marginal variances are read (the lazy covariance's diagonal): a
        ``B x M x 1 x d`` layout would make every point multiply its own copy of
        each GP's ``n x n`` cache (measured 6x slower at B = 256, n = 100).
        """
        batch, d = X.shape[:-2], X.shape[-1]
        post = self.model.posterior(X.reshape(-1, d), observation_noise=self.reference_variance)  # M x B x 1
        m_g = post.mean.squeeze(-1).transpose(-1, -2).reshape(*batch, -1)
        v_g = post.variance.squeeze(-1).transpose(-1, -2).reshape(*batch, -1).clamp_min(1e-30)
        m = self.eta - 0.5 * m_g**2
        v = m_g**2 * v_g + self.noise
        return m, v

    @t_batch_mode_transform(expected_q=1)
    def forward(self, X: torch.Tensor) -> torch.Tensor:
        m, v = self.moments(X)
        return fitbo_information(m, v)
