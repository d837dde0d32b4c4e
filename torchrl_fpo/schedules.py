"""ψ schedules: how each method picks the sampling distribution q_ψ for the next batch.

A schedule has two methods, called by the trainer once per iteration:
``propose(context) -> psi`` before collecting the batch, and
``observe(psi, context, value)`` once J of the resulting policy is known.
``context`` describes the policy the batch is collected with (its iteration
index and its J-estimation rollouts, from which a BO schedule computes a
fingerprint). Naive, Fixed and Random ignore the context.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import torch

from torchrl_fpo.evaluation import ExpectedReturnResult
from torchrl_fpo.variables import EnvVariable

__all__ = ["ScheduleContext", "PsiSchedule", "NaiveSchedule", "FixedSchedule", "RandomSchedule"]


@dataclass
class ScheduleContext:
    """The state of training when ψ is chosen for iteration ``iteration + 1``.

    Attributes:
        iteration: n, the index of the current policy π_n (0 before any update).
        num_iterations: N, the run's total number of iterations.
        evaluation: The J estimate of π_n (its rollouts give the fingerprint).
        extras: Anything else a custom trainer wants to pass along.
    """

    iteration: int
    num_iterations: int
    evaluation: ExpectedReturnResult | None = None
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def progress(self) -> float:
        """n / N, the GP's iteration input."""
        return self.iteration / max(self.num_iterations, 1)


class PsiSchedule(abc.ABC):
    """The ψ-strategy interface (see the module docstring)."""

    def __init__(self, variable: EnvVariable):
        if not isinstance(variable, EnvVariable):
            raise ValueError(f"variable must be an EnvVariable, got {type(variable).__name__}")
        self.variable = variable

    @abc.abstractmethod
    def propose(self, context: ScheduleContext) -> torch.Tensor:
        """ψ for the next batch (a ``psi_dim`` float64 tensor inside the bounds)."""

    def observe(self, psi: torch.Tensor, context: ScheduleContext, value: float) -> None:
        """Records that a batch drawn with ``psi`` from the policy of ``context`` led to J = ``value``."""

    def diagnostics(self) -> dict[str, float]:
        """Extra per-iteration numbers for the metrics file (e.g. GP hyperparameters)."""
        return {}


class NaiveSchedule(PsiSchedule):
    """θ ~ p(θ): ψ is the true parameter every iteration."""

    def propose(self, context):
        return self.variable.true_psi


class FixedSchedule(PsiSchedule):
    """ψ = ``psi`` every iteration (the paper's Fixed(x) baselines on Ant)."""

    def __init__(self, variable: EnvVariable, psi):
        super().__init__(variable)
        self.psi = variable.validate_psi(psi, "psi")

    def propose(self, context):
        return self.psi.clone()


class RandomSchedule(PsiSchedule):
    """ψ ~ Uniform(ψ domain), redrawn every iteration from a seeded generator.

    For a discrete θ with more than two values the uniform draw on the box is
    not a probability vector, so a flat Dirichlet draw is used instead.
    """

    def __init__(self, variable: EnvVariable, seed: int = 0):
        super().__init__(variable)
        self.generator = torch.Generator().manual_seed(int(seed))

    def propose(self, context):
        if self.variable.is_discrete and self.variable.psi_dim > 1:
            e = -torch.log(torch.rand(self.variable.psi_dim, generator=self.generator, dtype=torch.float64))
            return e / e.sum()
        return self.variable.sample_psi_uniform(self.generator)
