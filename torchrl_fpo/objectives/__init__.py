"""The policy optimisers (TRPOLoss, PPOLoss), their shared critic side (OnPolicyLoss) and TRPO's numeric helpers."""

from torchrl_fpo.objectives.base import OnPolicyLoss
from torchrl_fpo.objectives.functional import conjugate_gradient, fisher_vector_product
from torchrl_fpo.objectives.ppo import PPOLoss
from torchrl_fpo.objectives.trpo import TRPOLoss

__all__ = ["OnPolicyLoss", "PPOLoss", "TRPOLoss", "conjugate_gradient", "fisher_vector_product"]
