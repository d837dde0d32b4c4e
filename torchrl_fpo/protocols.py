"""Capabilities an env may declare, and how the library asks for them.

A capability is a method on the env's *class* (so a ``SerialEnv`` / ``ParallelEnv``,
which forward unknown attributes to their workers, is never probed through that
forwarding): :func:`supports` looks it up on ``type(env)``.

- :class:`SupportsNoiseGroups`: rows with the same group id share their randomness
  (common random numbers for :class:`~torchrl_fpo.evaluation.ExpectedReturn`).
- :class:`SupportsEpisodeQuota`: rows past a per-row step quota start no new episode
  (:class:`~torchrl_fpo.trainer.EpisodeBatchCollector` sets it around each batch).
"""

from __future__ import annotations

from typing import Protocol

import torch

__all__ = ["SupportsNoiseGroups", "SupportsEpisodeQuota", "supports", "SupportsClose"]


class SupportsNoiseGroups(Protocol):
    def set_noise_groups(self, groups: torch.Tensor | None) -> None:
        """Rows with equal ids share initial states and noise; ``None``: independent rows."""


class SupportsEpisodeQuota(Protocol):
    def set_episode_quota(self, quota: int | None) -> None:
        """From now on, rows whose clock reached ``quota`` start no new episode; ``None``: no quota."""


class SupportsClose(Protocol):
    def close(self) -> None:
        """Releases what the object holds (envs, worker processes); the trainer's shutdown calls it."""


def supports(env, capability: type) -> bool:
    """Whether ``env``'s class declares every method of the ``capability`` protocol."""
    if not getattr(capability, "_is_protocol", False):
        raise ValueError(f"capability must be a protocol class (e.g. SupportsNoiseGroups), got {capability!r}")
    methods = [name for name, value in vars(capability).items() if callable(value) and not name.startswith("_")]
    return all(callable(getattr(type(env), name, None)) for name in methods)
