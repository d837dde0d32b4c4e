"""Policy fingerprints (paper §3.3): a diagonal Gaussian fitted to the
states (S) or executed actions (A) of the J-estimation rollouts.

A fingerprint is packed as one float64 vector ``[μ₁ … μ_d, s₁ … s_d]`` (size
``2·d``), the layout :class:`~torchrl_fpo.bo.HellingerKernel` reads.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = ["gaussian_fingerprint", "state_fingerprint", "action_fingerprint", "STD_FLOOR"]

#: Standard deviations are floored here, so a fingerprint is always a proper Gaussian.
STD_FLOOR = 1e-6


def gaussian_fingerprint(
    rollouts: TensorDictBase, key: NestedKey, mask_key: NestedKey = "mask", std_floor: float = STD_FLOOR
) -> torch.Tensor:
    """Per-dimension mean and standard deviation of ``rollouts[key]`` over the valid steps.

    All rollouts are pooled unweighted; steps where ``rollouts[mask_key]`` is
    False (padding, or steps after an episode's end) are ignored. The standard
    deviation is the population one (divisor = number of steps), floored at
    ``std_floor``.

    Args:
        rollouts: A ``R x T`` (or ``N``) TensorDict, e.g. ``ExpectedReturnResult.rollouts``.
        key: The entry to fingerprint, a ``R x T x d`` tensor.
        mask_key: The entry marking valid steps (``R x T``); absent means all valid.

    Returns:
        A ``2·d`` float64 tensor ``[mean, std]``.
    """
    if key not in rollouts.keys(include_nested=True):
        raise KeyError(f"rollouts have no {key!r} entry (have {list(rollouts.keys(True, True))})")
    x = rollouts.get(key).to(torch.float64)
    bdims = rollouts.batch_dims
    x = x.reshape(-1, *x.shape[bdims:]).flatten(1) if x.ndim > bdims else x.reshape(-1, 1)
    if mask_key in rollouts.keys():
        mask = rollouts.get(mask_key).reshape(-1)
        x = x[mask]
    if x.shape[0] == 0:
        raise ValueError("no valid steps to fingerprint: every step is masked out")
    mean = x.mean(0)
    std = x.std(0, unbiased=False).clamp_min(std_floor)
    return torch.cat([mean, std])


def state_fingerprint(rollouts: TensorDictBase, obs_key: NestedKey = "observation") -> torch.Tensor:
    """FPO(S): the fingerprint of the states visited (the observations the policy acted on)."""
    return gaussian_fingerprint(rollouts, obs_key)


def action_fingerprint(rollouts: TensorDictBase, action_key: NestedKey = "action") -> torch.Tensor:
    """FPO(A): the fingerprint of the actions executed."""
    return gaussian_fingerprint(rollouts, action_key)
