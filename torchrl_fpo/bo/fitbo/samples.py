"""FITBO's log-hyperparameter priors and the joint samples the sampler draws."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

__all__ = ["FITBOPriors", "FITBOSamples"]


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
        return torch.cat(
            [self.log_lengthscales, self.log_outputscale[:, None], self.log_noise[:, None], self.log_xi[:, None]], -1
        )

    @property
    def num_samples(self) -> int:
        return self.log_xi.shape[0]
