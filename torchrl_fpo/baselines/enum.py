"""Enum (SPEC §10): the gradient of J by enumerating a discrete θ."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_fpo.schedules import ScheduleContext
from torchrl_fpo.trainer import BatchProcessor
from torchrl_fpo.transforms import SampleEnvVariable

__all__ = ["Enum"]


class Enum(BatchProcessor):
    """∇J = Σ_l p(θ_l)·∇J(θ_l, π): the batch split evenly over the support, each sample weighted.

    Before each batch the env rows are assigned to the L support values in
    turn (row r gets θ_{r mod L}); after collection every sample with θ = θ_l
    gets the weight ``p(θ_l)·N / N_l`` (N samples in all, N_l with θ_l), so the
    weighted surrogate is exactly ``Σ_l p(θ_l) · mean_l[ratio · Â]`` — the
    SPEC's ``p(θ_l)·L`` when the split is even, and still unbiased when early
    terminations make the per-value step counts differ.

    Args:
        theta_key: The batch entry holding θ.
    """

    def __init__(self, theta_key: str = "theta"):
        self.theta_key = theta_key
        self._probs: dict[float, float] | None = None
        self._diag: dict[str, float] = {}

    def before_collect(self, sampler: SampleEnvVariable, context: ScheduleContext) -> None:
        variable = sampler.variable
        if not variable.is_discrete:
            raise ValueError(f"Enum needs a discrete θ, got {type(variable).__name__}")
        batch = sampler.parent.batch_size
        values = variable.support.values.to(torch.float32)
        n = batch.numel()
        if n < values.numel():
            raise ValueError(f"Enum needs at least one env row per θ value ({values.numel()}), the env has {n}")
        sampler.fix(values[torch.arange(n) % values.numel()].reshape(*batch, 1))
        self._probs = {float(v): float(p) for v, p in zip(values.tolist(), variable.support.probs.tolist())}

    def process(self, batch: TensorDictBase, context: ScheduleContext) -> TensorDictBase:
        if self._probs is None:
            raise RuntimeError("Enum.process runs after before_collect, which assigns θ to the env rows")
        theta = batch.get(self.theta_key).reshape(-1)
        values, counts = theta.unique(return_counts=True)
        probs = self._probs
        weight = torch.zeros_like(theta)
        for v, c in zip(values.tolist(), counts.tolist()):
            if v not in probs:
                raise ValueError(f"batch has θ = {v}, outside the support {sorted(probs)}")
            weight[theta == v] = probs[v] * theta.numel() / c
        batch.set("weight", weight.reshape(*batch.shape, 1))
        self._diag = {f"enum_steps_theta{v:g}": float(c) for v, c in zip(values.tolist(), counts.tolist())}
        return batch

    def diagnostics(self) -> dict[str, float]:
        return dict(self._diag)
