"""Kernel families for FITBO: kernels of the form σ²·exp(−Σ_l D_l / ℓ_l²) for M hyperparameter samples, their
hyperparameter-free distances D_l precomputed once per call (the FPO kernel, and SE-ARD for test functions)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import torch
from gpytorch.kernels import Kernel, RBFKernel, ScaleKernel

from torchrl_fpo.bo.kernels import hellinger_squared
from torchrl_fpo.bo.model import FPOInputs, fpo_kernel

__all__ = ["KernelFamily", "ard_rbf_family", "fpo_kernel_family"]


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
        return fpo_kernel(layout, per_dimension, batch_shape=torch.Size([M]))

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
