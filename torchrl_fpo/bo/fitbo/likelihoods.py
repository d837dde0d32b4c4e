"""FITBO's likelihoods of the standardised outputs given M log-hyperparameter samples: the linearised one,
the warped one (positive g, normalised by the orthant probability) and its brute-force check over sign patterns."""

from __future__ import annotations

import math

import torch

from torchrl_fpo.bo.fitbo.families import KernelFamily
from torchrl_fpo.bo.fitbo.samples import FITBOSamples

__all__ = [
    "linearised_log_likelihood",
    "orthant_points",
    "warped_log_likelihood",
    "log_orthant_probability",
    "genz_cholesky",
    "sign_sum_log_likelihood",
    "LIKELIHOODS",
]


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
    ll = (
        -0.5 * (alpha**2).sum(-1)
        - torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        - 0.5 * r.shape[-1] * math.log(2 * math.pi)
    )
    return torch.where(failed | ~torch.isfinite(ll), torch.full_like(ll, -math.inf), ll)


_SOBOL: dict[tuple[int, int], torch.Tensor] = {}


def orthant_points(n: int, num_points: int, seed: int = 0) -> torch.Tensor:
    """``num_points x n`` scrambled Sobol points in (0, 1), fixed per (n, num_points, seed) (a deterministic rule)."""
    key = (n, num_points, seed)
    if key not in _SOBOL:
        pts = torch.quasirandom.SobolEngine(n, scramble=True, seed=seed).draw(num_points, dtype=torch.float64)
        _SOBOL[key] = pts.clamp(1e-12, 1 - 1e-12)
    return _SOBOL[key]


_SQRT_HALF = math.sqrt(0.5)


def _log_ndtr_and_ndtr(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(log Φ(x), Φ(x))`` from one erfc: Φ(−|x|) = ½·erfc(|x|/√2) is accurate in relative terms (about 1e-13)
    until it underflows near x = −37, where torch's asymptotic ``log_ndtr`` takes over; for x > 0,
    log Φ(x) = log(1 − Φ(−x)) is within 1.2e-16 absolute. (``torch.special.ndtr`` computes ½·(1 + erf) and loses the
    lower tail; ``torch.special.log_ndtr`` is accurate everywhere but four times the cost.)"""
    c = torch.special.erfc(x.abs() * _SQRT_HALF).mul_(0.5)  # Φ(−|x|)
    p = torch.where(x > 0, 1.0 - c, c)
    log_p = torch.log(p)
    under = (c == 0) & (x < 0)
    if bool(under.any()):
        log_p[under] = torch.special.log_ndtr(x[under])
    return log_p, p


def _truncated_normal_mean(a: torch.Tensor) -> torch.Tensor:
    """E[u | u > a] for u ~ N(0, 1): φ(a) / Φ(−a)."""
    return torch.exp(-0.5 * a * a - torch.special.log_ndtr(-a)) / math.sqrt(2 * math.pi)


def genz_cholesky(S: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(order, L)``: per covariance in ``S`` (``batch x n x n``) an ordering of its variables (``batch x n``, int64)
    and the lower Cholesky factor of the covariance in that order (``batch x n x n``, float64), the order chosen for
    GHK on P(g > 0): greedily, the variable least likely to be positive given those before it at their truncated
    means comes next (Genz's variable prioritisation), the factor built column by column as the order is chosen.
    Conditioning on the most constraining variables first makes the GHK weights far less variable, so few points
    give an accurate estimate (at n = 100 and short lengthscales, the natural order left 256 points several nats
    low)."""
    S = torch.as_tensor(S, dtype=torch.float64)
    B, n = S.shape[0], S.shape[-1]
    rows = torch.arange(B)
    C = torch.zeros(B, n, n, dtype=torch.float64)  # C[b, j, k]: the k-th Cholesky column's entry of variable j
    order = torch.zeros(B, n, dtype=torch.int64)
    remaining = torch.ones(B, n, dtype=torch.bool)
    mean = torch.zeros(B, n, dtype=torch.float64)  # each variable's conditional mean given the chosen ones ...
    R = S.clone()  # ... at their truncated means, and the covariance given them (the Schur complement)
    inf = torch.tensor(math.inf, dtype=torch.float64)
    for i in range(n):
        var = torch.diagonal(R, dim1=-2, dim2=-1)
        log_p = torch.where(remaining, torch.special.log_ndtr(mean / var.clamp_min(1e-300).sqrt()), inf)
        j = torch.argmin(log_p, dim=1)  # log P(g_j > 0 | chosen): the smallest goes next
        order[:, i] = j
        remaining[rows, j] = False
        sd = var[rows, j].clamp_min(1e-300).sqrt()
        col = torch.where(remaining, R[rows, :, j] / sd[:, None], 0.0)
        col[rows, j] = sd
        C[:, :, i] = col
        y = _truncated_normal_mean(-mean[rows, j] / sd)  # u_i > a = −mean / sd
        mean += col.mul(y[:, None]).masked_fill_(~remaining, 0.0)
        R.baddbmm_(col.unsqueeze(-1), col.unsqueeze(-2), alpha=-1.0)  # condition on variable j
    return order, torch.take_along_dim(C, order[:, :, None], 1)  # rows in the chosen order: lower triangular


ORTHANT_ORDERS = ("genz", "natural")
_GHK_BLOCK = 16  # dimensions whose conditioning on all earlier draws is one matrix product


def log_orthant_probability(
    L: torch.Tensor, num_points: int = 1024, order: str = "genz", seed: int = 0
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

    The loop over dimensions is sequential; all points and batch rows go through each step at once, and the
    sums Σ_{j<i} L_ij·u_j are split at blocks of 16 dimensions (the part from earlier blocks one batched matrix
    product per block, the block's own terms added as they are drawn), so the result equals the plain sum up to
    rounding (about 1e-15).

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
    Lf = L.detach().to(torch.float64).reshape(-1, n, n)
    if order == "genz":
        _, Lf = genz_cholesky(Lf @ Lf.transpose(-1, -2))
    B = Lf.shape[0]
    w1 = (1.0 - orthant_points(n, num_points, seed)).T.contiguous()  # n x N
    u = torch.empty(B, n, num_points, dtype=torch.float64)  # u[b, j, k]: the k-th point's j-th draw
    log_p = torch.zeros(B, num_points, dtype=torch.float64)
    inv_diag = (1.0 / torch.diagonal(Lf, dim1=-2, dim2=-1)).unsqueeze(-1)  # B x n x 1
    for s in range(0, n, _GHK_BLOCK):
        e = min(n, s + _GHK_BLOCK)
        # acc[:, i − s] = Σ_{j<i} L_ij·u_j: the earlier blocks' part by one product, this block's added as drawn
        acc = torch.bmm(Lf[:, s:e, :s], u[:, :s, :]) if s else torch.zeros(B, e - s, num_points, dtype=torch.float64)
        for i in range(s, e):
            minus_a = acc[:, i - s].mul_(inv_diag[:, i])  # −a_i, a_i = −Σ_{j<i} L_ij·u_j / L_ii
            log_tail, tail = _log_ndtr_and_ndtr(minus_a)  # log P(u_i > a_i), P(u_i > a_i)
            log_p += log_tail
            # u_i ~ N(0, 1) truncated to (a_i, ∞): Φ⁻¹(Φ(a) + w·Φ(−a)) = −Φ⁻¹((1 − w)·Φ(−a))
            ui = torch.special.ndtri(tail.mul_(w1[i]).clamp_min_(1e-300), out=u[:, i, :]).neg_()
            if i + 1 < e:
                acc[:, i + 1 - s :].addcmul_(Lf[:, i + 1 : e, i : i + 1], ui.unsqueeze(1))
    out = torch.logsumexp(log_p, -1) - math.log(num_points)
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
    return (
        _gaussian_log_density(L, g, failed)
        - torch.log(g).sum(-1)  # the Jacobian |dg/dy| = 1/g
        - log_orthant_probability(L_safe)
    )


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
    alpha = torch.linalg.solve_triangular(L.unsqueeze(1), (signs * g.unsqueeze(1)).unsqueeze(-1), upper=False).squeeze(
        -1
    )  # M x 2^n x n
    log_norm = -torch.log(L.diagonal(dim1=-2, dim2=-1)).sum(-1) - 0.5 * n * math.log(2 * math.pi)
    ll = torch.logsumexp(-0.5 * (alpha**2).sum(-1), -1) + log_norm - torch.log(g).sum(-1)
    return torch.where((info != 0) | ~torch.isfinite(ll), torch.full_like(ll, -math.inf), ll)


LIKELIHOODS = {"linearised": linearised_log_likelihood, "warped": warped_log_likelihood}
