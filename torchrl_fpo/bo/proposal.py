"""Maximising an acquisition over ψ with the context [n/N, fingerprint] fixed."""

from __future__ import annotations

import torch
from botorch.acquisition import AcquisitionFunction, UpperConfidenceBound
from botorch.acquisition.fixed_feature import FixedFeatureAcquisitionFunction
from botorch.models.model import Model
from botorch.optim import optimize_acqf

from torchrl_fpo.bo.model import FPOInputs

__all__ = ["ucb", "fix_context", "maximize_over_psi"]


def ucb(model: Model, kappa: float = 2.0) -> UpperConfidenceBound:
    """α(x) = μ(x) + κ·σ(x) (paper eq. 2): BoTorch's ``UpperConfidenceBound`` with ``beta = κ²``."""
    if not kappa >= 0:
        raise ValueError(f"kappa must be >= 0, got {kappa}")
    return UpperConfidenceBound(model, beta=float(kappa) ** 2)


def fix_context(acq: AcquisitionFunction, layout: FPOInputs, context: torch.Tensor) -> FixedFeatureAcquisitionFunction:
    """The acquisition as a function of ψ alone: columns ``[n/N, fingerprint]`` fixed to ``context``.

    Args:
        acq: An acquisition over the full ``D``-dimensional GP input.
        layout: The column layout.
        context: A ``1 + 2·d`` tensor ``[n/N, fingerprint]``.
    """
    context = torch.as_tensor(context, dtype=torch.float64).flatten()
    if context.numel() != len(layout.context_cols):
        raise ValueError(f"context must have {len(layout.context_cols)} entries [n/N, fingerprint], "
                         f"got {context.numel()}")
    return FixedFeatureAcquisitionFunction(acq, d=layout.dim, columns=layout.context_cols, values=context)


def maximize_over_psi(acq: AcquisitionFunction, layout: FPOInputs, psi_bounds: torch.Tensor, context: torch.Tensor,
                      *, num_restarts: int = 8, raw_samples: int = 256, seed: int | None = None,
                      maxiter: int = 200) -> tuple[torch.Tensor, float]:
    """argmax_ψ α([ψ, context]) inside ``psi_bounds`` by multi-start L-BFGS-B (BoTorch ``optimize_acqf``).

    Returns:
        ``(psi, value)``: a ``psi_dim`` float64 tensor inside the bounds and α there.
    """
    ff = fix_context(acq, layout, context)
    bounds = psi_bounds.to(torch.float64)
    options = {"maxiter": maxiter}
    if seed is not None:
        options["seed"] = int(seed)
    cand, value = optimize_acqf(ff, bounds=bounds, q=1, num_restarts=num_restarts, raw_samples=raw_samples,
                                options=options)
    psi = cand.detach().reshape(-1)
    # L-BFGS-B respects the box; guard against round-off just outside it
    psi = torch.minimum(torch.maximum(psi, bounds[0]), bounds[1])
    return psi, float(value)
