"""Baselines that change more than ψ: they plug into the loop as BatchProcessors."""

from torchrl_fpo.baselines.enum import Enum

__all__ = ["Enum"]
