"""Enum: the gradient of J by enumerating a discrete θ."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_fpo.schedules import ScheduleContext
from torchrl_fpo.processors import BatchProcessor
from torchrl_fpo.transforms import SampleEnvVariable

__all__ = ["Enum"]


class Enum(BatchProcessor):
    """∇J = Σ_l p(θ_l)·∇J(θ_l, π): the batch split evenly over the support, each sample weighted.

    Before each batch the env rows are assigned to the L support values in
    turn (row r gets θ_{r mod L}); after collection every sample of an episode
    with θ = θ_l gets the weight ``p(θ_l)·M / M_l`` (M episodes in the batch,
    M_l of them with θ_l). TRPO's surrogate averages over the N steps, so the
    weighted surrogate's gradient is ``(M/N) · Σ_l p(θ_l) · ĝ_l`` with ĝ_l the
    per-episode policy-gradient estimate for θ_l: the ``p(θ_l)·L`` on
    every trajectory when the split is even, and still Σ_l p_l ∇J(θ_l) (up to
    the global step scale TRPO normalises away) when early terminations make
    episodes of one θ shorter than another's. Weighting by step counts
    instead would scale each ĝ_l by 1 / (its mean episode length) and
    over-weight the θ whose episodes end early (Ant's fragile episodes).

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

    def after_collect(self, sampler: SampleEnvVariable, context: ScheduleContext) -> None:
        sampler.unfix()  # the J-rollouts and any later batch draw θ again

    def process(self, batch: TensorDictBase, context: ScheduleContext) -> TensorDictBase:
        if self._probs is None:
            raise RuntimeError("Enum.process runs after before_collect, which assigns θ to the env rows")
        theta = batch.get(self.theta_key).reshape(-1)
        ends = batch.get(("next", "done")).reshape(-1)
        if theta.numel() == 0 or not bool(ends[-1]):
            raise ValueError("Enum.process needs a batch of whole episodes (a flat batch whose last step is done)")
        probs = self._probs
        values = theta.unique().tolist()
        for v in values:
            if v not in probs:
                raise ValueError(f"batch has θ = {v}, outside the support {sorted(probs)}")
        missing = sorted(set(probs) - set(values))
        if missing:
            raise ValueError(f"batch has no episode with θ in {missing}: Enum needs every support value")
        episodes = int(ends.sum())
        weight = torch.zeros_like(theta)
        diag = {}
        for v in values:
            rows = theta == v
            m_l = int((ends & rows).sum())
            weight[rows] = probs[v] * episodes / m_l
            diag[f"enum_episodes_theta{v:g}"] = float(m_l)
            diag[f"enum_steps_theta{v:g}"] = float(rows.sum())
        batch.set("weight", weight.reshape(*batch.shape, 1))
        self._diag = diag
        return batch

    def diagnostics(self) -> dict[str, float]:
        return dict(self._diag)
