"""FITBO's acquisition: the batch of g-GPs the samples define and the moment-matched mixture's information gain."""

from __future__ import annotations

import torch
from botorch.acquisition import AcquisitionFunction
from botorch.models import SingleTaskGP
from botorch.models.transforms.input import InputTransform
from botorch.utils.transforms import t_batch_mode_transform
from gpytorch.constraints import GreaterThan
from gpytorch.likelihoods import GaussianLikelihood

from torchrl_fpo.bo.fitbo.families import KernelFamily
from torchrl_fpo.bo.fitbo.samples import FITBOSamples

__all__ = ["mixture_moments", "fitbo_information", "build_g_model", "FITBO"]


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


def build_g_model(
    X: torch.Tensor,
    y: torch.Tensor,
    samples: FITBOSamples,
    family: KernelFamily,
    input_transform: InputTransform | None = None,
) -> tuple[SingleTaskGP, torch.Tensor, torch.Tensor]:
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
    model = SingleTaskGP(
        X.expand(M, *X.shape),
        g,
        likelihood=likelihood,
        covar_module=kernel,
        outcome_transform=None,
        input_transform=input_transform,
    ).to(torch.float64)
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
            raise ValueError(
                f"model must have batch shape {tuple(eta.shape)} (one GP per sample), got {tuple(model.batch_shape)}"
            )
        self.register_buffer("eta", eta.to(torch.float64))
        self.register_buffer("noise", noise.to(torch.float64))
        self.reference_variance = reference_variance

    def moments(self, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-sample ``m_j``, ``v_j`` at ``X`` (``batch x 1 x d``) as two ``batch x M`` tensors.

        All the points go to the M GPs as one ``M x B x d`` batch and only the
        marginal variances are read (the lazy covariance's diagonal): a
        ``B x M x 1 x d`` layout would make every point multiply its own copy of
        each GP's ``n x n`` cache.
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
