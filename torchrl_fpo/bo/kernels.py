"""The Hellinger fingerprint kernel."""

from __future__ import annotations

import math

import torch
from gpytorch.kernels import Kernel

__all__ = ["HellingerKernel", "hellinger_log_bc", "hellinger_squared"]

_LOG2 = math.log(2.0)


def hellinger_log_bc(mu1: torch.Tensor, s1: torch.Tensor, mu2: torch.Tensor, s2: torch.Tensor) -> torch.Tensor:
    """Per-dimension log Bhattacharyya coefficient of two diagonal Gaussians (broadcasting)::

        log BC_k = ½·log(2·s₁ₖ·s₂ₖ / (s₁ₖ² + s₂ₖ²)) − (μ₁ₖ − μ₂ₖ)² / (4·(s₁ₖ² + s₂ₖ²))

    computed from ``log s`` so that tiny or huge scales stay finite.

    Returns:
        A tensor of the broadcast shape of the inputs (last dimension: k).
    """
    ss = s1.square() + s2.square()
    return 0.5 * (_LOG2 + s1.log() + s2.log() - ss.log()) - (mu1 - mu2).square() / (4.0 * ss)


def hellinger_squared(mu1, s1, mu2, s2, per_dimension: bool = False) -> torch.Tensor:
    """H² between diagonal Gaussians: ``1 − Π_k BC_k`` (joint), or the ``d`` values ``1 − BC_k``.

    ``−expm1(log BC)`` keeps H² accurate when the two Gaussians are close (up to the
    round-off of log BC, summed over d terms; a result a hair below 0 is clamped to 0).
    """
    log_bc = hellinger_log_bc(mu1, s1, mu2, s2) if per_dimension else _joint_log_bc(mu1, s1, mu2, s2)
    return (-torch.expm1(log_bc)).clamp_min(0.0)  # round-off can leave log BC a hair above 0


def _joint_log_bc(mu1, s1, mu2, s2) -> torch.Tensor:
    """``Σ_k log BC_k``, the same sum as ``hellinger_log_bc(...).sum(-1)`` with fewer pairwise operations.

    The ``log s`` terms are summed per side before broadcasting (they are
    separable); only ``log(s₁² + s₂²)`` and the mean term are formed for every
    pair. Without autograd the pairwise buffer is updated in place.
    """
    d = mu1.shape[-1]
    ss = s1.square() + s2.square()
    separable = 0.5 * (d * _LOG2 + s1.log().sum(-1) + s2.log().sum(-1))
    if torch.is_grad_enabled() and any(t.requires_grad for t in (mu1, s1, mu2, s2)):
        pair = 0.25 * ((mu1 - mu2).square() / ss).sum(-1) + 0.5 * ss.log().sum(-1)
    else:
        q = (mu1 - mu2).square_().div_(ss).mul_(0.25)
        pair = q.add_(ss.log_().mul_(0.5)).sum(-1)
    return separable - pair


def _same_in_every_batch(x: torch.Tensor) -> bool:
    """Whether every batch entry of ``x`` (``batch x n x c``; no batch counts as one) equals the first."""
    if x.dim() <= 2:
        return True
    return bool((x == x[(0,) * (x.dim() - 2)]).all())  # broadcast: no copy of an expanded input


def _rows_all_equal(x: torch.Tensor) -> bool:
    """Whether every row of ``x`` (``... x n x c``) equals its first (an O(n·c) check)."""
    return bool((x == x[..., :1, :]).all())


class HellingerKernel(Kernel):
    r"""k(x, x') = exp(−H²(x, x') / ℓ²) on packed diagonal-Gaussian fingerprints.

    An input row is ``[μ₁ … μ_d, s₁ … s_d]`` (``2·d`` columns, standard
    deviations > 0). H is the Hellinger distance between the two Gaussians,
    ``H² = 1 − Π_k BC_k`` ∈ [0, 1]; since H is an L² distance (between √p and
    √q), exp(−H²/ℓ²) is positive semi-definite for every ℓ > 0.

    With ``per_dimension=True`` the kernel is ``exp(−Σ_k (1 − BC_k) / ℓ_k²)``
    with one lengthscale per dimension (also PSD; it does not saturate in high
    dimension the way the joint H² does).

    Args:
        fingerprint_dim: d, the dimension of the fingerprinted quantity (inputs have ``2·d`` columns).
        per_dimension: Use the per-dimension form with ARD lengthscales.
        **kwargs: Passed to :class:`gpytorch.kernels.Kernel` (``active_dims``,
            ``lengthscale_prior``, ``lengthscale_constraint``, ``batch_shape``).

    Shapes: ``x1``: ``batch x n x 2d``, ``x2``: ``batch x m x 2d`` → ``batch x n x m``
    (``batch x n`` with ``diag=True``).
    """

    has_lengthscale = True
    cache_max_numel = 2**24  # the largest H² kept for reuse (elements; 128 MiB in float64)

    def __init__(self, fingerprint_dim: int, per_dimension: bool = False, **kwargs):
        if not isinstance(fingerprint_dim, int) or fingerprint_dim < 1:
            raise ValueError(f"fingerprint_dim must be a positive int, got {fingerprint_dim!r}")
        if "ard_num_dims" in kwargs:
            raise ValueError("ard_num_dims is set by per_dimension (one lengthscale per fingerprint dimension)")
        super().__init__(**kwargs)
        self.fingerprint_dim = fingerprint_dim
        self.per_dimension = per_dimension
        self._h2_cache: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        if per_dimension:  # one lengthscale per fingerprint dimension (inputs have 2·d columns, so not ARD)
            shape = (*self.batch_shape, 1, fingerprint_dim)
            self.raw_lengthscale = torch.nn.Parameter(torch.zeros(shape, dtype=self.raw_lengthscale.dtype))

    def _split(self, x: torch.Tensor):
        d = self.fingerprint_dim
        if x.shape[-1] != 2 * d:
            raise ValueError(
                f"HellingerKernel(fingerprint_dim={d}) needs inputs with {2 * d} columns "
                f"[means, stds], got {x.shape[-1]}"
            )
        return x[..., :d], x[..., d:]

    def _pairwise_h2(self, x1, x2, mu1, s1, mu2, s2) -> torch.Tensor:
        """H² for every pair, reused while the inputs stay the same or only grow.

        H² depends on the data only, not on ℓ, yet GPyTorch recomputes the kernel
        at every marginal-likelihood step of a fit, where this O(n²·d) term is
        most of the cost. The last symmetric result (inputs against themselves)
        is kept (when no input needs a gradient, so no autograd graph is held) and reused when both inputs are
        equal by value to the last ones (an O(n·d) check); when the last ones
        are their leading rows (BO's data after a new observation, see
        :meth:`inherit_cache`), only the new rows and columns are computed.
        """
        cacheable = not (x1.requires_grad or x2.requires_grad)
        if cacheable and self._h2_cache is not None:
            c1, c2, h2 = self._h2_cache
            n1, n2 = c1.shape[-2], c2.shape[-2]  # the cached rows and columns
            if (
                c1.shape[:-2] == x1.shape[:-2]
                and c2.shape[:-2] == x2.shape[:-2]
                and c1.shape[-1] == x1.shape[-1]
                and n1 <= x1.shape[-2]
                and n2 <= x2.shape[-2]
                and c1.dtype == x1.dtype
                and c1.device == x1.device
                and torch.equal(c1, x1[..., :n1, :])
                and torch.equal(c2, x2[..., :n2, :])
            ):
                if n1 == x1.shape[-2] and n2 == x2.shape[-2]:
                    return h2
                pair = lambda a, b: hellinger_squared(  # noqa: E731
                    mu1[..., a, :].unsqueeze(-2),
                    s1[..., a, :].unsqueeze(-2),
                    mu2[..., b, :].unsqueeze(-3),
                    s2[..., b, :].unsqueeze(-3),
                    self.per_dimension,
                )
                col = -2 if self.per_dimension else -1  # H²'s column dimension (per-dimension H² ends in d)
                top = torch.cat([h2, pair(slice(None, n1), slice(n2, None))], dim=col)
                out = torch.cat([top, pair(slice(n1, None), slice(None))], dim=col - 1)
                self._store(x1, x2, out)
                return out
        batch = torch.broadcast_shapes(x1.shape[:-2], x2.shape[:-2])
        if cacheable and len(batch) and _same_in_every_batch(x1) and _same_in_every_batch(x2):
            # one block repeated over the batch: a proposal's raw samples put the same fingerprint (the fixed
            # context) against copies of the training inputs, so compute it once (no gradient is asked for)
            first = lambda t: t[(0,) * (t.dim() - 2)]  # noqa: E731 - each input's own batch rank
            one = self._pairwise_h2(first(x1), first(x2), *(first(t) for t in (mu1, s1, mu2, s2)))
            return one.expand(*batch, *one.shape)
        if cacheable and x1.shape[-2] > 1 and x1.shape != x2.shape and _rows_all_equal(x1):
            # every row the same fingerprint: a proposal's candidates differ in ψ only, their context is fixed
            one = self._pairwise_h2(x1[..., :1, :], x2, mu1[..., :1, :], s1[..., :1, :], mu2, s2)
            return (
                one.expand(*one.shape[:-3], x1.shape[-2], *one.shape[-2:])
                if self.per_dimension
                else one.expand(*one.shape[:-2], x1.shape[-2], one.shape[-1])
            )
        h2 = hellinger_squared(
            mu1.unsqueeze(-2), s1.unsqueeze(-2), mu2.unsqueeze(-3), s2.unsqueeze(-3), self.per_dimension
        )
        if cacheable:
            self._store(x1, x2, h2)
        return h2

    def _store(self, x1, x2, h2):
        # only symmetric blocks of several rows (the training inputs against themselves, what a fit and a
        # posterior's cache use), and none smaller than the one kept: a proposal's test-vs-train blocks and its
        # candidates against themselves (several rows when they go to the GP as one set) change every call and
        # would evict the one worth keeping
        kept = self._h2_cache[0].shape[-2] if self._h2_cache is not None else 0
        if (
            x1.shape == x2.shape
            and x1.shape[-2] > 1
            and x1.shape[-2] >= kept
            and h2.numel() <= self.cache_max_numel
            and torch.equal(x1, x2)
        ):
            self._h2_cache = (x1.clone(), x2.clone(), h2)

    def clear_cache(self) -> None:
        """Drops the kept H²."""
        self._h2_cache = None

    def inherit_cache(self, other: HellingerKernel) -> None:
        """Starts from ``other``'s kept H² (a kernel of the previous model: the data it saw lead this one's)."""
        if not isinstance(other, HellingerKernel):
            raise TypeError(f"other must be a HellingerKernel, got {type(other).__name__}")
        if other.per_dimension == self.per_dimension and other.fingerprint_dim == self.fingerprint_dim:
            self._h2_cache = other._h2_cache

    def forward(
        self, x1: torch.Tensor, x2: torch.Tensor, diag: bool = False, last_dim_is_batch: bool = False, **params
    ) -> torch.Tensor:
        if last_dim_is_batch:
            raise NotImplementedError("HellingerKernel does not support last_dim_is_batch")
        mu1, s1 = self._split(x1)
        mu2, s2 = self._split(x2)
        ls = self.lengthscale  # batch x 1 x (1 | d)
        if diag:
            h2 = hellinger_squared(mu1, s1, mu2, s2, self.per_dimension)  # batch x n (x d)
            if self.per_dimension:
                return torch.exp(-(h2 / ls.square()).sum(-1))
            return torch.exp(-h2 / ls.square().squeeze(-1))
        h2 = self._pairwise_h2(x1, x2, mu1, s1, mu2, s2)  # batch x n x m (x d)
        if self.per_dimension:
            return torch.exp(-(h2 / ls.unsqueeze(-2).square()).sum(-1))
        return torch.exp(-h2 / ls.square())
