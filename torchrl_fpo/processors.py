"""BatchProcessor: the seam where a method changes what the TRPO step sees (Enum, EPOpt, OFFER)."""

from __future__ import annotations

from tensordict import TensorDictBase

from torchrl_fpo.schedules import ScheduleContext
from torchrl_fpo.transforms import SampleEnvVariable

__all__ = ["BatchProcessor"]


class BatchProcessor:
    """Changes what the TRPO step sees; the default changes nothing.

    ``before_collect`` may pin θ per env row (``sampler.fix``, Enum) or set ψ, and
    ``after_collect`` undoes it (Enum unpins); ``process`` receives the batch with advantages computed and returns the
    batch for the policy step: a subset (EPOpt) or the same samples with a
    ``"weight"`` entry (Enum, OFFER). The critic is always fitted on the
    whole batch.
    """

    def bind(self, actor, loss) -> None:
        """Called once by the trainer with the policy and the loss (OFFER reads per-episode gradients)."""

    def before_collect(self, sampler: SampleEnvVariable, context: ScheduleContext) -> None:
        pass

    def after_collect(self, sampler: SampleEnvVariable, context: ScheduleContext) -> None:
        """After the batch is collected (before its advantages): undo what ``before_collect`` set."""

    def process(self, batch: TensorDictBase, context: ScheduleContext) -> TensorDictBase:
        return batch

    def diagnostics(self) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict:
        """What later batches depend on beyond the constructor's arguments (none here)."""
        return {}

    def load_state_dict(self, state: dict) -> None:
        if state:
            raise ValueError(f"{type(self).__name__} has no state, got keys {sorted(state)}")
