"""Running observation normalisation, updated once per batch and frozen in between.

:class:`RunningObservationNorm` is the first layer of the policy (and of the critic, which shares
the same instance): ``(x − mean) / sqrt(var + eps)``, clipped to ``±clip``. Its statistics change only
when :meth:`RunningObservationNorm.update` is called: the trainer calls it once per iteration, after
the TRPO step and the critic's fit, with the batch's raw observations. So within an iteration the
behaviour policy that collected the batch, the surrogate and KL of the policy step and the critic fit
all see one fixed normalisation; then the statistics are updated, and the J-rollouts of the updated
policy and the next batch both use the new ones (the policy J scores is the one that collects next). Because the
statistics are buffers of the policy module, they
are saved with it (checkpoints, ``final_policy.pt``) and a loaded policy acts on raw observations.

TorchRL's ``ObservationNorm`` keeps a fixed loc/scale and ``VecNorm`` updates at every env step;
neither freezes its statistics over a batch, hence this module.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["RunningObservationNorm", "normalizers_of"]


class RunningObservationNorm(nn.Module):
    """``clamp((x − mean) / sqrt(var + eps), −clip, clip)`` with mean / var over every sample seen.

    The statistics merge batches exactly (Chan et al.'s parallel update in float64), so the result
    equals the mean / population variance of all samples passed to :meth:`update` so far. Before the
    first update it is the identity (mean 0, var 1).

    Args:
        dim: Size of the last dimension of the inputs.
        in_key: The tensordict key whose values :meth:`update` is fed with (the trainer reads it).
        clip: Bound on the normalised values (``math.inf``: no clipping).
        eps: Added to the variance.
    """

    def __init__(self, dim: int, *, in_key: str = "observation", clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"dim must be a positive int, got {dim!r}")
        if not isinstance(clip, (int, float)) or isinstance(clip, bool) or not clip > 0:
            raise ValueError(f"clip must be a number > 0 (math.inf for none), got {clip!r}")
        if not isinstance(eps, (int, float)) or isinstance(eps, bool) or not (eps > 0 and math.isfinite(eps)):
            raise ValueError(f"eps must be a finite number > 0, got {eps!r}")
        self.dim = dim
        self.in_key = in_key
        self.clip = float(clip)
        self.eps = float(eps)
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        # float32 copies used in forward (recomputed at each update and on load)
        self.register_buffer("_loc", torch.zeros(dim), persistent=False)
        self.register_buffer("_inv_scale", torch.ones(dim), persistent=False)
        self._refresh()
        self.register_load_state_dict_post_hook(lambda module, _keys: module._refresh())

    def _refresh(self) -> None:
        with torch.no_grad():
            self._loc.copy_(self.mean.to(self._loc.dtype))
            self._inv_scale.copy_((self.var + self.eps).rsqrt().to(self._inv_scale.dtype))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merges the samples ``x`` (``[..., dim]``; every leading index is one sample) into the statistics."""
        if not isinstance(x, torch.Tensor) or x.shape[-1:] != (self.dim,):
            raise ValueError(
                f"x must be a tensor with last dimension {self.dim}, got "
                f"{tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__}"
            )
        x = x.reshape(-1, self.dim).to(torch.float64)
        n = x.shape[0]
        if n == 0:
            return
        if not torch.isfinite(x).all():
            raise ValueError(
                f"x holds non-finite values ({int((~torch.isfinite(x)).any(-1).sum())} of {n} samples); "
                f"the statistics were left unchanged"
            )
        b_mean = x.mean(0)
        b_m2 = ((x - b_mean) ** 2).sum(0)
        total = self.count + n
        delta = b_mean - self.mean
        m2 = self.var * self.count + b_m2 + delta**2 * self.count * n / total
        self.mean.add_(delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)
        self._refresh()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = (x - self._loc) * self._inv_scale
        return y if math.isinf(self.clip) else y.clamp(-self.clip, self.clip)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, in_key={self.in_key!r}, clip={self.clip}, count={int(self.count)}"


def normalizers_of(*modules: nn.Module) -> list[RunningObservationNorm]:
    """The distinct :class:`RunningObservationNorm` instances inside ``modules`` (a shared one once)."""
    found: dict[int, RunningObservationNorm] = {}
    for module in modules:
        for m in module.modules():
            if isinstance(m, RunningObservationNorm):
                found.setdefault(id(m), m)
    return list(found.values())
