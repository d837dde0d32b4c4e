"""The FPO GP: J(π_{n+1}) as a function of [ψ, n/N, fingerprint(π_n)]."""

from __future__ import annotations

import copy
import logging
import warnings
from dataclasses import dataclass

import gpytorch
import torch
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.input import Normalize
from botorch.models.transforms.outcome import Standardize
from gpytorch.kernels import RBFKernel, ScaleKernel
from gpytorch.mlls import ExactMarginalLogLikelihood
from gpytorch.priors import GammaPrior, LogNormalPrior

from torchrl_fpo.bo.kernels import HellingerKernel

__all__ = [
    "FPOInputs",
    "fpo_kernel",
    "make_fpo_gp",
    "fit_fpo_gp",
    "gp_hyperparameters",
    "hyperparameter_state",
    "inherit_kernel_caches",
    "warm_start",
    "check_max_points",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FPOInputs:
    """Column layout of the GP input ``x = [ψ, n/N, fingerprint]``.

    Attributes:
        psi_dim: Number of ψ columns (first).
        fingerprint_dim: d of the fingerprint (``2·d`` columns, last).
    """

    psi_dim: int
    fingerprint_dim: int

    @property
    def psi_cols(self) -> list[int]:
        return list(range(self.psi_dim))

    @property
    def iteration_col(self) -> int:
        return self.psi_dim

    @property
    def fingerprint_cols(self) -> list[int]:
        start = self.psi_dim + 1
        return list(range(start, start + 2 * self.fingerprint_dim))

    @property
    def context_cols(self) -> list[int]:
        return [self.iteration_col, *self.fingerprint_cols]

    @property
    def dim(self) -> int:
        return self.psi_dim + 1 + 2 * self.fingerprint_dim


def fpo_kernel(
    layout: FPOInputs, per_dimension: bool = False, batch_shape: torch.Size = torch.Size(), priors: bool = False
) -> ScaleKernel:
    """The FPO kernel ``σ²·k_ψ(ψ, ψ')·k_n(n, n')·k_fp(fgp, fgp')``, the one both surrogates use.

    k_ψ is an ARD squared exponential on the ψ columns, k_n a squared exponential on n/N, k_fp the
    :class:`HellingerKernel` on the fingerprint columns.

    Args:
        layout: The column layout.
        per_dimension: Use the per-dimension Hellinger form.
        batch_shape: The kernels' batch shape (FITBO: ``[M]``, one member per hyperparameter sample).
        priors: Put the UCB GP's hyperparameter priors on it (Gamma(3, 6) on the ψ and n lengthscales,
            LogNormal(−0.5, 1) on the fingerprint's, Gamma(2, 0.15) on σ²); FITBO samples its own.
    """
    b = torch.Size(batch_shape)
    ls_prior = (lambda: GammaPrior(3.0, 6.0)) if priors else (lambda: None)
    k_psi = RBFKernel(
        ard_num_dims=layout.psi_dim, active_dims=layout.psi_cols, batch_shape=b, lengthscale_prior=ls_prior()
    )
    k_n = RBFKernel(active_dims=[layout.iteration_col], batch_shape=b, lengthscale_prior=ls_prior())
    k_fp = HellingerKernel(
        layout.fingerprint_dim,
        per_dimension=per_dimension,
        active_dims=layout.fingerprint_cols,
        batch_shape=b,
        lengthscale_prior=LogNormalPrior(-0.5, 1.0) if priors else None,
    )
    return ScaleKernel(k_psi * k_n * k_fp, batch_shape=b, outputscale_prior=GammaPrior(2.0, 0.15) if priors else None)


def make_fpo_gp(
    train_X: torch.Tensor,
    train_Y: torch.Tensor,
    layout: FPOInputs,
    psi_bounds: torch.Tensor,
    per_dimension: bool = False,
    standardize: bool = True,
) -> SingleTaskGP:
    """A ``SingleTaskGP`` with the FPO kernel (:func:`fpo_kernel`, with its priors).

    ψ is normalised to the unit cube (by ``psi_bounds``) before k_ψ; the
    fingerprint columns reach the Hellinger kernel raw. Outputs are
    standardised; constant mean; Gaussian noise; float64.

    Args:
        train_X: A ``n x D`` tensor, ``D = layout.dim``.
        train_Y: A ``n x 1`` tensor.
        layout: The column layout.
        psi_bounds: A ``2 x psi_dim`` tensor.
        per_dimension: Use the per-dimension Hellinger form.
        standardize: Standardise the outputs (an outcome transform); ``False`` for
            outputs already on the model's scale (:func:`fit_fpo_gp`'s window).
    """
    if train_X.ndim != 2 or train_X.shape[-1] != layout.dim:
        raise ValueError(f"train_X must be n x {layout.dim} ([psi, n/N, fingerprint]), got {tuple(train_X.shape)}")
    if train_Y.shape != (train_X.shape[0], 1):
        raise ValueError(f"train_Y must be {train_X.shape[0]} x 1, got {tuple(train_Y.shape)}")
    X, Y = train_X.to(torch.float64), train_Y.to(torch.float64)
    covar = fpo_kernel(layout, per_dimension, priors=True)
    normalize = Normalize(layout.dim, indices=layout.psi_cols, bounds=psi_bounds.to(torch.float64))
    return SingleTaskGP(
        X, Y, covar_module=covar, input_transform=normalize, outcome_transform=Standardize(m=1) if standardize else None
    ).to(torch.float64)


def check_max_points(name: str, value) -> None:
    """Raises unless ``value`` is ``None`` or an int >= 2 (a window of observations)."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 2):
        raise ValueError(f"{name} must be an int >= 2 or None, got {value!r}")


def warm_start(model: SingleTaskGP, previous: SingleTaskGP) -> None:
    """Starts ``model`` from ``previous``: its hyperparameters and its kernels' kept H²."""
    model.load_state_dict(hyperparameter_state(previous), strict=False)
    inherit_kernel_caches(model, previous)


def inherit_kernel_caches(model: SingleTaskGP, previous: SingleTaskGP) -> None:
    """Hands ``previous``'s kept Hellinger H² to ``model`` (same kernel structure, data extended by new rows)."""
    for new, old in zip(
        (m for m in model.modules() if isinstance(m, HellingerKernel)),
        (m for m in previous.modules() if isinstance(m, HellingerKernel)),
    ):
        new.inherit_cache(old)


def hyperparameter_state(model: SingleTaskGP) -> dict:
    """Everything learnt, nothing derived from the data (the outcome transform's means / stds)."""
    return {k: v.clone() for k, v in model.state_dict().items() if not k.startswith("outcome_transform")}


def fit_fpo_gp(
    model: SingleTaskGP,
    previous: SingleTaskGP | None = None,
    jitters: tuple[float, ...] = (1e-8, 1e-6, 1e-4),
    maxiter: int = 100,
    max_attempts: int = 2,
    max_points: int | None = None,
) -> tuple[SingleTaskGP, bool]:
    """Fits the hyperparameters by maximum marginal likelihood, never raising.

    Starts from ``previous``'s hyperparameters when given (warm start); L-BFGS-B
    runs at most ``maxiter`` iterations per attempt. The retries of a failed
    optimisation are BoTorch's own (``fit_gpytorch_mll``'s ``max_attempts``, each
    restarting from hyperparameters drawn from the priors). What BoTorch lacks is
    added here: when every attempt fails numerically the fit is retried with a
    larger Cholesky jitter, and if that fails too the previous hyperparameters are
    kept (or the initial ones) and a warning is logged, instead of raising.

    Each L-BFGS-B iteration costs O(n³) in the n training points, so with
    ``max_points`` the marginal likelihood is that of the most recent
    ``max_points`` points only (subset of data), their outputs standardised with
    all n points' mean and standard deviation so the noise, output scale and mean
    carry over unchanged; the returned model conditions on all n points with those
    hyperparameters. This bounds the fit's cost at O(max_points³) per iteration
    (plus one O(n³) factorisation for the posterior).

    Args:
        model: A model from :func:`make_fpo_gp` (modified in place and returned).
        previous: The last fitted model, whose hyperparameters start the fit.
        jitters: Cholesky jitters tried in turn.
        maxiter: L-BFGS-B iterations per attempt.
        max_attempts: ``fit_gpytorch_mll``'s attempts per jitter.
        max_points: Fit on the most recent points only (``None``: all).

    Returns:
        ``(model, ok)``: the model in eval mode and whether a fit succeeded.
    """
    check_max_points("max_points", max_points)
    if previous is not None:
        warm_start(model, previous)
    model.train()  # BoTorch keeps the raw inputs in train mode
    if max_points is not None and model.train_targets.shape[-1] > max_points:
        window = SingleTaskGP(
            model.train_inputs[0][-max_points:],
            model.train_targets[-max_points:].unsqueeze(-1),
            likelihood=copy.deepcopy(model.likelihood),
            covar_module=copy.deepcopy(model.covar_module),
            mean_module=copy.deepcopy(model.mean_module),
            input_transform=copy.deepcopy(model.input_transform),
            outcome_transform=None,
        )
        for k in window.modules():  # the copied H² is of all points, never the window's: drop it
            if isinstance(k, HellingerKernel):
                k.clear_cache()
        start = hyperparameter_state(model)
        window, ok = fit_fpo_gp(window, jitters=jitters, maxiter=maxiter, max_attempts=max_attempts)
        model.load_state_dict(hyperparameter_state(window), strict=False)
        model.eval()
        if ok and not _posterior_is_finite(model):  # fitted on the window, ill-conditioned on all the points
            msg = "FPO GP: the window's hyperparameters fail on all points; keeping the previous ones"
            log.warning(msg)
            warnings.warn(msg, RuntimeWarning, stacklevel=2)
            model.train()
            model.load_state_dict(start, strict=False)
            model.eval()
            ok = False
        return model, ok
    start = hyperparameter_state(model)
    for jitter in jitters:
        try:
            with gpytorch.settings.cholesky_jitter(float_value=jitter, double_value=jitter), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                mll = ExactMarginalLogLikelihood(model.likelihood, model)
                fit_gpytorch_mll(mll, optimizer_kwargs={"options": {"maxiter": maxiter}}, max_attempts=max_attempts)
            model.eval()
            if _posterior_is_finite(model):
                return model, True
        except Exception as err:  # noqa: BLE001 - any numerical failure: retry, then fall back
            log.debug("GP fit failed with jitter %g: %s", jitter, err)
        model.load_state_dict(start, strict=False)
    msg = "FPO GP: every fit failed; keeping the previous hyperparameters"
    log.warning(msg)
    warnings.warn(msg, RuntimeWarning, stacklevel=2)
    model.eval()
    return model, False


def _posterior_is_finite(model: SingleTaskGP) -> bool:
    try:
        post = model.posterior(_raw_inputs(model)[:2])
        return bool(torch.isfinite(post.mean).all() and torch.isfinite(post.variance).all())
    except Exception as err:  # noqa: BLE001 - a failed factorisation counts as not finite
        log.debug("FPO GP posterior failed: %s", err)
        return False


def _raw_inputs(model: SingleTaskGP) -> torch.Tensor:
    X = model.train_inputs[0]
    return model.input_transform.untransform(X) if model.input_transform is not None else X


def gp_hyperparameters(model: SingleTaskGP, layout: FPOInputs, psi_names: list[str] | None = None) -> dict[str, float]:
    """The fitted hyperparameters as flat floats, for the metrics file."""
    covar = model.covar_module
    k_psi, k_n, k_fp = covar.base_kernel.kernels
    names = psi_names or [f"psi_{i}" for i in range(layout.psi_dim)]
    out = {f"gp_ls_{n}": float(v) for n, v in zip(names, k_psi.lengthscale.detach().flatten())}
    out["gp_ls_iteration"] = float(k_n.lengthscale.detach().flatten()[0])
    ls_fp = k_fp.lengthscale.detach().flatten()
    if ls_fp.numel() == 1:
        out["gp_ls_fingerprint"] = float(ls_fp[0])
    else:
        out.update({f"gp_ls_fingerprint_{i}": float(v) for i, v in enumerate(ls_fp)})
    out["gp_outputscale"] = float(covar.outputscale.detach())
    out["gp_noise"] = float(model.likelihood.noise.detach().flatten()[0])
    return out
