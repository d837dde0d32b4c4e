"""TRPOLoss and its pure numeric helpers."""

from torchrl_fpo.objectives.functional import conjugate_gradient, fisher_vector_product
from torchrl_fpo.objectives.trpo import TRPOLoss

__all__ = ["TRPOLoss", "conjugate_gradient", "fisher_vector_product"]
