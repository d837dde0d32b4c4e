"""FITBO (Ru, McLeod, Granziol & Osborne, ICML 2018) for maximisation, on BoTorch.

Model: ``f(x) = η − ½·g(x)²`` with ``g ~ GP(0, k)`` and ``η = y_max + ξ``, ``ξ > 0``
the unknown global maximum. M joint samples of (kernel hyperparameters,
noise, ξ) are drawn from their posterior by elliptical slice sampling on the
logs, under log-normal priors and the linearised likelihood

    y ~ N(η − ½·m_g², diag(m_g)·K·diag(m_g) + σ_n²·I),   m_g = K (K + σ_n² I)⁻¹ g,  g = √(2(η − y)).

For each sample j, a GP on g (one member of a batched ``SingleTaskGP``) gives
``m_gj, v_gj`` at x, hence ``m_j = η_j − ½·m_gj²`` and ``v_j = m_gj²·v_gj + σ²_n,j``.
The acquisition is the moment-matched mixture's information gain

    α(x) = ½·log V − (1/2M)·Σ_j log v_j,   V = (1/M)·Σ_j (v_j + m_j²) − m̄²,

which is ≥ 0 (Jensen: V ≥ mean v_j ≥ exp(mean log v_j)) and grows where the samples disagree.

Everything works on standardised outputs (the priors assume them) and on the
inputs as the kernel sees them (the caller normalises, e.g. by an input transform).

The package: ``samples.py`` (priors and joint samples), ``families.py`` (the kernel families),
``likelihoods.py`` (linearised and warped), ``sampler.py`` (elliptical slice chains),
``acquisition.py`` (the g-GPs and the FITBO acquisition).
"""

from torchrl_fpo.bo.fitbo.acquisition import FITBO, build_g_model, fitbo_information, mixture_moments
from torchrl_fpo.bo.fitbo.families import KernelFamily, ard_rbf_family, fpo_kernel_family
from torchrl_fpo.bo.fitbo.likelihoods import (
    LIKELIHOODS,
    linearised_log_likelihood,
    log_orthant_probability,
    sign_sum_log_likelihood,
    warped_log_likelihood,
)
from torchrl_fpo.bo.fitbo.sampler import FITBOSampler, elliptical_slice_step
from torchrl_fpo.bo.fitbo.samples import FITBOPriors, FITBOSamples

__all__ = [
    "FITBOPriors",
    "FITBOSamples",
    "KernelFamily",
    "ard_rbf_family",
    "fpo_kernel_family",
    "elliptical_slice_step",
    "FITBOSampler",
    "linearised_log_likelihood",
    "warped_log_likelihood",
    "log_orthant_probability",
    "sign_sum_log_likelihood",
    "mixture_moments",
    "fitbo_information",
    "build_g_model",
    "FITBO",
    "LIKELIHOODS",
]
