"""Enum: the gradient of J by enumerating a discrete θ."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_fpo.processors import BatchProcessor
from torchrl_fpo.schedules import ScheduleContext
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

    A θ of several entries (a discrete :class:`~torchrl_fpo.variables.ProductVariable`)
    enumerates every combination of its parts' values.

    Args:
        theta_key: The batch entry holding θ.
    """

    def __init__(self, theta_key: str = "theta"):
        self.theta_key = theta_key
        self._probs: dict[tuple[float, ...], float] | None = None
        self._diag: dict[str, float] = {}

    def before_collect(self, sampler: SampleEnvVariable, context: ScheduleContext) -> None:
        variable = sampler.variable
        if not variable.is_discrete:
            raise ValueError(f"Enum needs a discrete θ, got {type(variable).__name__}")
        batch = sampler.parent.batch_size
        d = variable.theta_dim
        values = variable.support.values.to(torch.float32).reshape(-1, d)
        L, n = values.shape[0], batch.numel()
        if n < L:
            raise ValueError(f"Enum needs at least one env row per θ value ({L}), the env has {n}")
        sampler.fix(values[torch.arange(n) % L].reshape(*batch, d))
        self._probs = {tuple(v): float(p) for v, p in zip(values.tolist(), variable.support.probs.tolist())}

    def after_collect(self, sampler: SampleEnvVariable, context: ScheduleContext) -> None:
        sampler.unfix()  # the J-rollouts and any later batch draw θ again

    def process(self, batch: TensorDictBase, context: ScheduleContext) -> TensorDictBase:
        if self._probs is None:
            raise RuntimeError("Enum.process runs after before_collect, which assigns θ to the env rows")
        theta = batch.get(self.theta_key)
        theta = theta.reshape(-1, theta.shape[-1])
        ends = batch.get(("next", "done")).reshape(-1)
        if theta.shape[0] == 0 or not bool(ends[-1]):
            raise ValueError("Enum.process needs a batch of whole episodes (a flat batch whose last step is done)")
        probs = self._probs
        values, index = torch.unique(theta, dim=0, return_inverse=True)
        keys = [tuple(v) for v in values.tolist()]
        for v in keys:
            if v not in probs:
                raise ValueError(f"batch has θ = {_label(v)}, outside the support {_labels(sorted(probs))}")
        missing = sorted(set(probs) - set(keys))
        if missing:
            raise ValueError(f"batch has no episode with θ in {_labels(missing)}: Enum needs every support value")
        episodes = int(ends.sum())
        weight = torch.zeros(theta.shape[0], dtype=theta.dtype, device=theta.device)
        diag = {}
        for i, v in enumerate(keys):
            rows = index == i
            m_l = int((ends & rows).sum())
            weight[rows] = probs[v] * episodes / m_l
            tag = "_".join(f"{x:g}" for x in v)
            diag[f"enum_episodes_theta{tag}"] = float(m_l)
            diag[f"enum_steps_theta{tag}"] = float(rows.sum())
        batch.set("weight", weight.reshape(*batch.shape, 1))
        self._diag = diag
        return batch

    def diagnostics(self) -> dict[str, float]:
        return dict(self._diag)


def _label(value: tuple[float, ...]) -> str:
    return f"{value[0]:g}" if len(value) == 1 else "(" + ", ".join(f"{x:g}" for x in value) + ")"


def _labels(values) -> str:
    return "[" + ", ".join(_label(v) for v in values) + "]"
