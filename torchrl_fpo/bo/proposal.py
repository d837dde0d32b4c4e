"""Maximising an acquisition over ψ with the context [n/N, fingerprint] fixed."""

from __future__ import annotations

import torch
from botorch.acquisition import AcquisitionFunction, UpperConfidenceBound
from botorch.acquisition.fixed_feature import FixedFeatureAcquisitionFunction
from botorch.generation.gen import gen_candidates_scipy
from botorch.models.model import Model
from botorch.optim import optimize_acqf

from torchrl_fpo.bo.model import FPOInputs

__all__ = [
    "PointwiseUCB",
    "ucb",
    "fix_context",
    "maximize_over_psi",
    "maximize_over_psi_on_grid",
    "search_psi",
    "PSI_SEARCHES",
]

PSI_SEARCHES = ("multistart", "grid", "auto")
"""How ψ is searched: BoTorch's multi-start L-BFGS-B (:func:`maximize_over_psi`), a dense grid refined by
L-BFGS-B from its best point (:func:`maximize_over_psi_on_grid`, one-dimensional ψ), or ``"auto"``: the
grid for a one-dimensional ψ, multi-start otherwise."""


class _DensePosterior:
    """The marginal posterior of an exact single-output ``SingleTaskGP`` (constant mean, homoskedastic
    Gaussian noise, ``Standardize`` or no outcome transform) from one Cholesky factor of its training
    covariance: mean = m + k*ᵀ·(K + σ²I)⁻¹·(y − m), variance = k** − ‖L⁻¹·k*‖², both untransformed.

    GPyTorch's posterior (under BoTorch's ``fast_pred_var``) factorises the n × n covariance twice at its
    first call, once for the mean's solve and once for a root of its inverse, then multiplies by that
    n × n root; here one factorisation serves both, and a batch of points costs one triangular solve.
    The means are GPyTorch's to the bit on the tested models and the variances agree to round-off
    (tested); ``benchmarks/bo_proposal_parts.py`` times both.
    """

    def __init__(self, model):
        X = model.train_inputs[0]
        with torch.no_grad():
            K = model.covar_module(X).to_dense()
            K.diagonal().add_(model.likelihood.noise.reshape(()))
            L, info = torch.linalg.cholesky_ex(K)
        if int(info) != 0:
            raise torch.linalg.LinAlgError("the training covariance is not positive definite")
        self.L, self.X = L, X
        self.constant = model.mean_module.constant.detach().reshape(())
        self.alpha = torch.cholesky_solve((model.train_targets - self.constant).unsqueeze(-1), L)
        tf = getattr(model, "outcome_transform", None)
        self.y_mean = tf.means.reshape(()) if tf is not None else None
        self.y_std = tf.stdvs.reshape(()) if tf is not None else None
        self.covar = model.covar_module

    def __call__(self, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and variance at the (input-transformed) ``m x D`` points ``X``."""
        Ks = self.covar(X, self.X).to_dense()  # m x n
        mean = self.constant + (Ks @ self.alpha).squeeze(-1)
        V = torch.linalg.solve_triangular(self.L, Ks.transpose(-1, -2), upper=False)
        var = self.covar(X, diag=True) - V.square().sum(-2)
        if self.y_std is not None:
            mean, var = mean * self.y_std + self.y_mean, var * self.y_std.square()
        return mean, var

    @staticmethod
    def supports(model) -> bool:
        from botorch.models import SingleTaskGP
        from botorch.models.transforms.outcome import Standardize
        from gpytorch.likelihoods import GaussianLikelihood
        from gpytorch.means import ConstantMean

        tf = getattr(model, "outcome_transform", None)
        return (
            type(model) is SingleTaskGP
            and type(model.likelihood) is GaussianLikelihood
            and type(model.mean_module) is ConstantMean
            and model.num_outputs == 1
            and model.train_inputs[0].dim() == 2
            and (tf is None or type(tf) is Standardize)
            and not model.training
        )


class PointwiseUCB(UpperConfidenceBound):
    """BoTorch's ``UpperConfidenceBound`` with a batch of single points evaluated as one set of points.

    The analytic acquisition sees ``b x 1 x D`` inputs; BoTorch asks the GP for ``b`` posteriors of one
    point each, and GPyTorch then pairs every point with its own copy of the training inputs
    (``b x (n + 1) x D``). Here the ``b`` points go to the GP as one ``b x D`` set: the posterior's
    marginal means and variances are the same numbers (to round-off; tested), and each training input
    is met once. An optimiser's 256 raw samples at n = 1000 cost a fraction of the time
    (``benchmarks/bo_scaling.py``). For a plain exact ``SingleTaskGP`` (FPO's GP) the marginals come from
    :class:`_DensePosterior`, built at the first call and kept while the model's data and
    hyperparameters stay the same; other models go through their own ``posterior``.
    """

    _dense: _DensePosterior | None = None
    _dense_key: tuple | None = None

    def __init__(self, model: Model, beta: float, *, dense: bool = True, **kwargs):
        super().__init__(model, beta=beta, **kwargs)
        self.use_dense = bool(dense)  # False: always the model's own posterior

    def _dense_posterior(self) -> _DensePosterior | None:
        model = self.model
        if not self.use_dense or self.posterior_transform is not None or not _DensePosterior.supports(model):
            return None
        key = (
            id(model.train_inputs[0]),
            id(model.train_targets),
            tuple(p.detach().clone() for p in model.parameters()),
        )
        if (
            self._dense is None
            or self._dense_key is None
            or self._dense_key[:2] != key[:2]
            or not all(torch.equal(a, b) for a, b in zip(self._dense_key[2], key[2]))
        ):
            self._dense, self._dense_key = _DensePosterior(model), key
        return self._dense

    def _mean_and_sigma(self, X, compute_sigma: bool = True, min_var: float = 1e-12):
        if X.dim() < 3 or X.shape[-2] != 1:
            return super()._mean_and_sigma(X, compute_sigma, min_var)
        self.to(X)
        batch = X.shape[:-2]
        dense = self._dense_posterior()
        if dense is not None:
            mean, var = dense(self.model.transform_inputs(X.reshape(-1, X.shape[-1])))
            mean = mean.reshape(*batch, -1)  # the shapes of the posterior path below
            if not compute_sigma:
                return mean, None
            return mean, var.clamp_min(min_var).sqrt().reshape(mean.shape)
        posterior = self.model.posterior(X=X.reshape(-1, X.shape[-1]), posterior_transform=self.posterior_transform)
        mean = posterior.mean.reshape(*batch, -1)
        if not compute_sigma:
            return mean, None
        return mean, posterior.variance.clamp_min(min_var).sqrt().reshape(mean.shape)


def ucb(model: Model, kappa: float = 2.0, dense: bool = True) -> UpperConfidenceBound:
    """α(x) = μ(x) + κ·σ(x) (paper eq. 2): BoTorch's ``UpperConfidenceBound`` with ``beta = κ²``
    (:class:`PointwiseUCB`, its batch of points evaluated as one set; ``dense=False``: always through the
    model's own posterior)."""
    if not kappa >= 0:
        raise ValueError(f"kappa must be >= 0, got {kappa}")
    return PointwiseUCB(model, beta=float(kappa) ** 2, dense=dense)


def fix_context(acq: AcquisitionFunction, layout: FPOInputs, context: torch.Tensor) -> FixedFeatureAcquisitionFunction:
    """The acquisition as a function of ψ alone: columns ``[n/N, fingerprint]`` fixed to ``context``.

    Args:
        acq: An acquisition over the full ``D``-dimensional GP input.
        layout: The column layout.
        context: A ``1 + 2·d`` tensor ``[n/N, fingerprint]``.
    """
    context = torch.as_tensor(context, dtype=torch.float64).flatten()
    if context.numel() != len(layout.context_cols):
        raise ValueError(
            f"context must have {len(layout.context_cols)} entries [n/N, fingerprint], got {context.numel()}"
        )
    return FixedFeatureAcquisitionFunction(acq, d=layout.dim, columns=layout.context_cols, values=context)


def maximize_over_psi(
    acq: AcquisitionFunction,
    layout: FPOInputs,
    psi_bounds: torch.Tensor,
    context: torch.Tensor,
    *,
    num_restarts: int = 8,
    raw_samples: int = 256,
    seed: int | None = None,
    maxiter: int = 200,
) -> tuple[torch.Tensor, float]:
    """argmax_ψ α([ψ, context]) inside ``psi_bounds`` by multi-start L-BFGS-B (BoTorch ``optimize_acqf``).

    Returns:
        ``(psi, value)``: a ``psi_dim`` float64 tensor inside the bounds and α there.
    """
    ff = fix_context(acq, layout, context)
    bounds = psi_bounds.to(torch.float64)
    options = {"maxiter": maxiter}
    if seed is not None:
        options["seed"] = int(seed)
    cand, value = optimize_acqf(
        ff, bounds=bounds, q=1, num_restarts=num_restarts, raw_samples=raw_samples, options=options
    )
    psi = cand.detach().reshape(-1)
    # L-BFGS-B respects the box; guard against round-off just outside it
    psi = torch.minimum(torch.maximum(psi, bounds[0]), bounds[1])
    return psi, float(value)


def maximize_over_psi_on_grid(
    acq: AcquisitionFunction,
    layout: FPOInputs,
    psi_bounds: torch.Tensor,
    context: torch.Tensor,
    *,
    points: int = 256,
    maxiter: int = 200,
) -> tuple[torch.Tensor, float]:
    """argmax_ψ α([ψ, context]) for a one-dimensional ψ: α on ``points`` evenly spaced values of ψ (both
    ends of the box included), evaluated as one batch without gradients, then L-BFGS-B started from the
    best of them; the better of the two is returned. Deterministic (no seed).

    One refinement from the best grid point finds the maximum whenever the grid resolves the peak that holds
    it: at 256 points the spacing is 1/255 of the box, far below the ψ lengthscales a GP fitted to FPO's data
    has. It costs one batched posterior and one short local search, where a multi-start search over the same
    raw points runs several (``benchmarks/bo_share.py``).

    Returns:
        ``(psi, value)``: a one-element float64 tensor inside the bounds and α there.

    Raises:
        ValueError: if ψ is not one-dimensional or ``points`` < 2.
    """
    if layout.psi_dim != 1:
        raise ValueError(
            f"the grid search needs a one-dimensional psi, got psi_dim={layout.psi_dim} (use maximize_over_psi)"
        )
    if isinstance(points, bool) or not isinstance(points, int) or points < 2:
        raise ValueError(f"points must be an int >= 2, got {points!r}")
    ff = fix_context(acq, layout, context)
    bounds = psi_bounds.to(torch.float64)
    lo, hi = bounds[0], bounds[1]
    grid = lo + (hi - lo) * torch.linspace(0, 1, points, dtype=torch.float64).unsqueeze(-1)
    grid = torch.minimum(torch.maximum(grid, lo), hi).unsqueeze(1)  # lo + (hi - lo) can round past hi
    with torch.no_grad():
        values = ff(grid)
    best = int(values.argmax())
    cand, value = gen_candidates_scipy(
        grid[best : best + 1].clone(), ff, lower_bounds=lo, upper_bounds=hi, options={"maxiter": maxiter}
    )
    psi, refined = cand.detach().reshape(-1), float(value.reshape(-1)[0])
    if not refined > float(values[best]):  # the local search did not improve on the grid (or failed)
        return grid[best].reshape(-1).clone(), float(values[best])
    return torch.minimum(torch.maximum(psi, lo), hi), refined


def search_psi(
    search: str,
    acq: AcquisitionFunction,
    layout: FPOInputs,
    psi_bounds: torch.Tensor,
    context: torch.Tensor,
    *,
    num_restarts: int,
    raw_samples: int,
    seed: int | None,
    maxiter: int,
) -> tuple[torch.Tensor, float]:
    """The ψ search ``search`` (one of :data:`PSI_SEARCHES`); the grid has ``raw_samples`` points."""
    if search not in PSI_SEARCHES:
        raise ValueError(f"search must be one of {PSI_SEARCHES}, got {search!r}")
    if search == "grid" or (search == "auto" and layout.psi_dim == 1):
        return maximize_over_psi_on_grid(acq, layout, psi_bounds, context, points=raw_samples, maxiter=maxiter)
    return maximize_over_psi(
        acq, layout, psi_bounds, context, num_restarts=num_restarts, raw_samples=raw_samples, seed=seed, maxiter=maxiter
    )
