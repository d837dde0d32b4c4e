"""Baselines that change more than ψ: they plug into the loop as BatchProcessors."""

from torchrl_fpo.baselines.enum import Enum
from torchrl_fpo.baselines.epopt import EPOpt, episode_returns

__all__ = ["Enum", "EPOpt", "episode_returns"]
