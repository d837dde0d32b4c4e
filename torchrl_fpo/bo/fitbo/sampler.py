"""Elliptical slice sampling of FITBO's joint hyperparameter posterior, M chains warm-started across calls."""

from __future__ import annotations

import math
from typing import Callable

import torch

from torchrl_fpo.bo.fitbo.families import KernelFamily
from torchrl_fpo.bo.fitbo.likelihoods import LIKELIHOODS
from torchrl_fpo.bo.fitbo.samples import FITBOPriors, FITBOSamples
from torchrl_fpo.bo.model import check_max_points

__all__ = ["elliptical_slice_step", "FITBOSampler"]


def elliptical_slice_step(
    x: torch.Tensor,
    prior_mean: torch.Tensor,
    prior_std: torch.Tensor,
    log_lik: Callable[[torch.Tensor], torch.Tensor],
    cur_ll: torch.Tensor,
    generator: torch.Generator,
    max_shrinks: int = 100,
) -> tuple[torch.Tensor, torch.Tensor]:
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
        likelihood: ``"warped"`` (the default, :func:`warped_log_likelihood`) or ``"linearised"``
            (:func:`linearised_log_likelihood`, the FITBO reference's approximation).
        priors: The log-hyperparameter priors.
        seed: Seeds the chains.
    """

    def __init__(
        self,
        family: KernelFamily,
        num_samples: int = 20,
        *,
        burn_in: int = 300,
        warm_burn_in: int = 10,
        max_points: int | None = 100,
        likelihood: str = "warped",
        priors: FITBOPriors | None = None,
        seed: int = 0,
    ):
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
