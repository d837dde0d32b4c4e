"""Baselines that change more than ψ: BatchProcessors in the FPO loop (Enum, EPOpt, OFFER), and ALOQ's own loop."""

from torchrl_fpo.baselines.aloq import ALOQ, ALOQTrainer
from torchrl_fpo.baselines.enum import Enum
from torchrl_fpo.baselines.epopt import EPOpt, episode_returns
from torchrl_fpo.baselines.offer import OFFER, second_moment_step

__all__ = ["ALOQ", "ALOQTrainer", "Enum", "EPOpt", "OFFER", "episode_returns", "second_moment_step"]
