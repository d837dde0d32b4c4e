"""EPOpt(ε) (Rajeswaran et al., 2017): the policy step on the ε tail of the batch's returns."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from torchrl_fpo.processors import BatchProcessor
from torchrl_fpo.schedules import ScheduleContext

__all__ = ["EPOpt", "episode_returns"]


def episode_returns(batch: TensorDictBase, reward_key=("next", "reward"), done_key=("next", "done")):
    """``(returns, episode_of_step)``: each episode's undiscounted return and, per step, its episode index.

    ``batch`` is a flat batch of whole episodes, each contiguous and ending with ``done``."""
    ends = batch.get(done_key).reshape(-1)
    if ends.numel() == 0 or not bool(ends[-1]):
        raise ValueError("the batch must hold whole episodes (a flat batch whose last step is done)")
    episode = torch.cumsum(ends.to(torch.int64), 0) - ends.to(torch.int64)  # steps up to and with the k-th done: k
    reward = batch.get(reward_key).reshape(-1).to(torch.float64)
    returns = torch.zeros(int(ends.sum()), dtype=torch.float64).index_add_(0, episode, reward)
    return returns, episode


class EPOpt(BatchProcessor):
    """Keeps, for the policy step, only the episodes whose return lies in the ε tail of the batch.

    θ is drawn from p(θ) (pair it with ``NaiveSchedule``). For the first ``warmup`` iterations every
    episode is kept; from iteration ``warmup + 1`` on, with ``t`` the ε-quantile of the batch's
    episode returns (linear interpolation between order statistics, numpy's default):

    - ``tail="lower"``: the episodes with return ≤ t (EPOpt's CVaR_ε objective; ε = 0.2 on the
      cliff walker, where the rare event is a loss);
    - ``tail="upper"``: the episodes with return ≥ t (the paper's use on HalfCheetah, ε = 0.8, whose
      rare event is a bonus: the top 20 %).

    Ties with the threshold are kept, so at least one episode always is. The advantages were computed
    on the whole batch before the subset is taken, and the critic is fitted on the whole batch (the
    trainer does both); TRPO normalises the kept advantages among themselves.

    Args:
        epsilon: The quantile, in (0, 1).
        tail: ``"lower"`` or ``"upper"``.
        warmup: Iterations that use the whole batch (50 in the paper).
    """

    def __init__(self, epsilon: float = 0.2, tail: str = "lower", warmup: int = 50):
        if isinstance(epsilon, bool) or not isinstance(epsilon, (int, float)) or not 0 < epsilon < 1:
            raise ValueError(f"epsilon must be a number in (0, 1), got {epsilon!r}")
        if tail not in ("lower", "upper"):
            raise ValueError(f"tail must be 'lower' or 'upper', got {tail!r}")
        if isinstance(warmup, bool) or not isinstance(warmup, int) or warmup < 0:
            raise ValueError(f"warmup must be an int >= 0, got {warmup!r}")
        self.epsilon = float(epsilon)
        self.tail = tail
        self.warmup = warmup
        self._diag: dict[str, float] = {}

    def process(self, batch: TensorDictBase, context: ScheduleContext) -> TensorDictBase:
        returns, episode = episode_returns(batch)
        n = context.iteration + 1  # the iteration this batch serves
        if n <= self.warmup:
            self._diag = {
                "epopt_threshold": math.nan,
                "epopt_kept_episodes": float(returns.numel()),
                "epopt_kept_fraction": 1.0,
            }
            return batch
        threshold = torch.quantile(returns, self.epsilon)
        keep = returns <= threshold if self.tail == "lower" else returns >= threshold
        self._diag = {
            "epopt_threshold": float(threshold),
            "epopt_kept_episodes": float(keep.sum()),
            "epopt_kept_fraction": float(keep.sum()) / returns.numel(),
        }
        return batch[keep[episode]]

    def diagnostics(self) -> dict[str, float]:
        return dict(self._diag)

    def __repr__(self) -> str:
        return f"EPOpt(epsilon={self.epsilon}, tail={self.tail!r}, warmup={self.warmup})"
