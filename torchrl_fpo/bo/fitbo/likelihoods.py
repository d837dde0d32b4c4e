"""FITBO's likelihoods of the standardised outputs given M log-hyperparameter samples: the linearised one,
the warped one (positive g, normalised by the orthant probability) and its brute-force check over sign patterns."""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy import special

from torchrl_fpo.bo.fitbo.families import KernelFamily
from torchrl_fpo.bo.fitbo.samples import FITBOSamples

__all__ = ["linearised_log_likelihood", "warped_log_likelihood", "log_orthant_probability", "genz_cholesky",
           "sign_sum_log_likelihood",
           "LIKELIHOODS"]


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


def _orthant_points(n: int, num_points: int, seed: int = 0) -> torch.Tensor:
    """``num_points x n`` scrambled Sobol points in (0, 1), fixed per (n, num_points, seed) (a deterministic rule)."""
    key = (n, num_points, seed)
    if key not in _SOBOL:
        pts = torch.quasirandom.SobolEngine(n, scramble=True, seed=seed).draw(num_points, dtype=torch.float64)
        _SOBOL[key] = pts.clamp(1e-12, 1 - 1e-12)
    return _SOBOL[key]


def genz_cholesky(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(order, L)``: per covariance in ``S`` (``batch x n x n``) an ordering of its variables (``batch x n``) and
    the lower Cholesky factor of the covariance in that order (``batch x n x n``), the order chosen for
    GHK on P(g > 0): greedily, the variable least likely to be positive given those before it at their truncated
    means comes next (Genz's variable prioritisation), the factor built column by column as the order is chosen.
    Conditioning on the most constraining variables first makes the GHK weights far less variable, so few points
    give an accurate estimate (at n = 100 and short lengthscales, the natural order left 256 points several nats
    low)."""
    B, n = S.shape[0], S.shape[-1]
    rows = np.arange(B)
    C = np.zeros((B, n, n))  # C[b, j, k]: the k-th Cholesky column's entry of (original) variable j
    order = np.zeros((B, n), dtype=np.int64)
    remaining = np.ones((B, n), dtype=bool)
    mean = np.zeros((B, n))  # each variable's conditional mean given the chosen ones at their truncated means
    var = np.diagonal(S, axis1=-2, axis2=-1).copy()  # ... and its conditional variance
    for i in range(n):
        log_p = np.where(remaining, special.log_ndtr(mean / np.sqrt(np.maximum(var, 1e-300))), np.inf)
        j = np.argmin(log_p, axis=1)  # log P(g_j > 0 | chosen): the smallest goes next
        order[:, i] = j
        remaining[rows, j] = False
        sd = np.sqrt(np.maximum(var[rows, j], 1e-300))
        col = (S[rows, :, j] - np.einsum("bjk,bk->bj", C[:, :, :i], C[rows, j, :i])) / sd[:, None]
        col = np.where(remaining, col, 0.0)
        col[rows, j] = sd
        C[:, :, i] = col
        a = -mean[rows, j] / sd  # u_i > a: the truncated standard normal's mean
        y = np.exp(-0.5 * a * a - special.log_ndtr(-a)) / math.sqrt(2 * math.pi)
        mean += np.where(remaining, col * y[:, None], 0.0)
        var -= np.where(remaining, col * col, 0.0)
    return order, np.take_along_axis(C, order[:, :, None], 1)  # rows in the chosen order: lower triangular


ORTHANT_ORDERS = ("genz", "natural")


def log_orthant_probability(L: torch.Tensor, num_points: int = 1024, order: str = "genz", seed: int = 0
                            ) -> torch.Tensor:
    """log P(g > 0) for g ~ N(0, L·Lᵀ), by the GHK (Geweke–Hajivassiliou–Keane) estimator on fixed QMC points,
    the variables taken in Genz's order.

    With g = L·u, u ~ N(0, I), the event g > 0 is, dimension by dimension,
    u_i > a_i = −(Σ_{j<i} L_ij·u_j) / L_ii. GHK draws each u_i from N(0, 1)
    truncated to that set (by inverting Φ at a point of a scrambled Sobol
    sequence) and averages Π_i P(u_i > a_i) over the points:
    ``P ≈ (1/N)·Σ_k Π_i Φ(−a_i^(k))``. The variables are first reordered, most
    constraining first, and L refactorised in that order (:func:`genz_cholesky`):
    the estimate is unbiased in any order, but its log is biased low by about half
    the weights' relative variance over N, which the order decides. The points
    and the ordering rule are fixed, so the result is a deterministic function of
    L (as a slice sampler needs). Its accuracy against lengthscale is in
    ``benchmarks/results/fitbo_likelihoods.md``.

    Args:
        L: A ``batch x n x n`` lower Cholesky factor.
        num_points: N, the QMC points.
        order: ``"genz"`` (the default) or ``"natural"``, the variables in L's own order (the estimator before
            the reordering; kept to measure what the reordering changes).
        seed: The Sobol sequence's scrambling (another seed: another draw of the estimator's error).

    Returns:
        A ``batch`` tensor.
    """
    if order not in ORTHANT_ORDERS:
        raise ValueError(f"order must be one of {ORTHANT_ORDERS}, got {order!r}")
    if isinstance(num_points, bool) or not isinstance(num_points, int) or num_points < 1:
        raise ValueError(f"num_points must be a positive int, got {num_points!r}")
    n = L.shape[-1]
    batch = L.shape[:-2]
    Ln = L.detach().to(torch.float64).reshape(-1, n, n).numpy()
    if order == "genz":
        _, Ln = genz_cholesky(Ln @ np.swapaxes(Ln, -1, -2))
    w1 = np.ascontiguousarray(1.0 - _orthant_points(n, num_points, seed).numpy().T)  # n x N
    # numpy / scipy rather than torch: the loop is sequential over the n dimensions and its arrays are small,
    # so the time goes to per-operation overhead, which numpy's is the smaller of.
    u = np.zeros((Ln.shape[0], n, num_points))  # u[b, j, k]: the k-th point's j-th draw
    log_p = np.zeros((Ln.shape[0], num_points))
    neg_inv_diag = -1.0 / np.diagonal(Ln, axis1=-2, axis2=-1)
    for i in range(n):
        a = np.matmul(Ln[:, i : i + 1, :i], u[:, :i, :])[:, 0, :] * neg_inv_diag[:, i, None]
        log_tail = special.log_ndtr(-a)  # log P(u_i > a_i)
        log_p += log_tail
        # u_i ~ N(0, 1) truncated to (a_i, ∞): Φ⁻¹(Φ(a) + w·Φ(−a)) = −Φ⁻¹((1 − w)·Φ(−a))
        u[:, i, :] = -special.ndtri(np.maximum(w1[i] * np.exp(log_tail), 1e-300))
    out = torch.from_numpy(special.logsumexp(log_p, axis=-1) - math.log(num_points))
    return out.to(L.dtype).reshape(batch)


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
