"""Pure numeric helpers of TRPO: conjugate gradient and Fisher-vector products."""

from __future__ import annotations

from typing import Callable, Sequence

import torch

__all__ = ["conjugate_gradient", "fisher_vector_product", "flat_grad", "flatten", "unflatten_into"]


def conjugate_gradient(
    matvec: Callable[[torch.Tensor], torch.Tensor],
    b: torch.Tensor,
    iters: int = 10,
    residual_tol: float = 1e-10,
) -> torch.Tensor:
    """Approximately solves ``A x = b`` for a symmetric positive definite ``A``.

    Standard CG (Hestenes & Stiefel) started at ``x = 0``::

        r₀ = p₀ = b
        αₖ = rₖᵀrₖ / pₖᵀA pₖ,   xₖ₊₁ = xₖ + αₖ pₖ,   rₖ₊₁ = rₖ − αₖ A pₖ
        pₖ₊₁ = rₖ₊₁ + (rₖ₊₁ᵀrₖ₊₁ / rₖᵀrₖ) pₖ

    Args:
        matvec: ``v -> A v`` for ``n`` vectors.
        b: An ``n`` tensor.
        iters: Maximum number of iterations (exact after ``n`` in exact arithmetic).
        residual_tol: Stop when ``rᵀr`` falls below this.

    Returns:
        An ``n`` tensor ``x``.
    """
    if b.ndim != 1:
        raise ValueError(f"b must be a 1-D tensor, got shape {tuple(b.shape)}")
    if iters < 1:
        raise ValueError(f"iters must be >= 1, got {iters}")
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = r.dot(r)
    for _ in range(iters):
        if rr <= residual_tol:
            break
        Ap = matvec(p)
        alpha = rr / p.dot(Ap)
        x = x + alpha * p
        r = r - alpha * Ap
        rr_new = r.dot(r)
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def flatten(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
    """Concatenates tensors into one flat vector."""
    return torch.cat([t.reshape(-1) for t in tensors])


def unflatten_into(flat: torch.Tensor, tensors: Sequence[torch.Tensor]) -> None:
    """Copies consecutive slices of ``flat`` into ``tensors`` in place."""
    i = 0
    for t in tensors:
        n = t.numel()
        t.data.copy_(flat[i : i + n].view_as(t))
        i += n
    if i != flat.numel():
        raise ValueError(f"flat has {flat.numel()} entries, the tensors hold {i}")


def flat_grad(output: torch.Tensor, params: Sequence[torch.Tensor], **kwargs) -> torch.Tensor:
    """∂output/∂params as one flat vector (zeros for unused parameters)."""
    grads = torch.autograd.grad(output, params, allow_unused=True, **kwargs)
    return flatten([torch.zeros_like(p) if g is None else g for g, p in zip(grads, params)])


def fisher_vector_product(
    kl_grad: torch.Tensor,
    params: Sequence[torch.Tensor],
    v: torch.Tensor,
    damping: float = 0.0,
) -> torch.Tensor:
    """(F + damping·I) v by double backpropagation of the mean KL.

    At the current parameters the Hessian of ``KL(π_old ‖ π_θ)`` is the Fisher
    information matrix F, so ``F v = ∇_θ (∇_θ KL · v)``.

    Args:
        kl_grad: The flat gradient of the mean KL, built with ``create_graph=True``.
        params: The parameters it was taken with respect to.
        v: An ``n`` vector.
        damping: Added multiple of the identity.

    Returns:
        An ``n`` tensor.
    """
    hv = flat_grad(kl_grad.dot(v), params, retain_graph=True)
    return hv + damping * v
