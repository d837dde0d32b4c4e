"""Baselines that change more than ψ: they plug into the loop as BatchProcessors."""

from torchrl_fpo.baselines.enum import Enum
from torchrl_fpo.baselines.epopt import EPOpt, episode_returns
from torchrl_fpo.baselines.offer import OFFER, second_moment_step

__all__ = ["Enum", "EPOpt", "OFFER", "episode_returns", "second_moment_step"]
