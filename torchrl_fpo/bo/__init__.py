"""Bayesian optimisation of ψ: the Hellinger fingerprint kernel, the FPO GP, UCB (and FITBO)."""

from torchrl_fpo.bo.kernels import HellingerKernel, hellinger_squared

__all__ = ["HellingerKernel", "hellinger_squared"]
