"""Whole-episode TRPO batches from a TorchRL collector over a batched env."""

from __future__ import annotations

import contextlib
import math

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType

from torchrl_fpo.models import sampling_policy
from torchrl_fpo.protocols import SupportsEpisodeQuota, supports

__all__ = ["EpisodeBatchCollector", "whole_episode_mask"]


def whole_episode_mask(done: torch.Tensor, steps_per_row: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Which steps of a ``B x T`` collection form the batch, rllab-style.

    Each row runs episodes back to back from ``t = 0``; an episode is kept, whole,
    if it starts before the row has ``steps_per_row`` kept steps. Whether an
    episode is kept never depends on its own length, so the batch is an
    unbiased sample of episodes.

    Args:
        done: A ``B x T`` (or ``B x T x 1``) bool tensor of ``("next", "done")``.
        steps_per_row: The per-row quota.

    Returns:
        ``(mask, complete)``: the ``B x T`` mask of kept steps, and whether
        every kept episode has finished within the ``T`` steps (if not, collect more).
    """
    d = done.reshape(done.shape[0], done.shape[1])
    B, T = d.shape
    t = torch.arange(T).expand(B, T)
    prev_done = torch.zeros_like(d)
    prev_done[:, 1:] = d[:, :-1]
    start = torch.where(prev_done, t, torch.zeros_like(t)).cummax(1).values  # start index of each step's episode
    episode = d.to(torch.int64).cumsum(1) - d.to(torch.int64)
    finished = episode < d.sum(1, keepdim=True)
    wanted = start < steps_per_row
    # complete once every row's in-flight episode (after its last done) starts at or past the quota
    last_done = torch.where(d, t, torch.full_like(t, -1)).max(1).values
    complete = bool((last_done + 1 >= steps_per_row).all())
    return wanted & finished, complete


class EpisodeBatchCollector:
    """TRPO batches of whole episodes from a TorchRL :class:`~torchrl.collectors.Collector`.

    The env has ``num_envs`` rows (all its batch dimensions together); each batch starts with a reset (so a new ψ
    takes effect), and each row contributes whole episodes until it has
    ``ceil(batch_size / num_envs)`` steps (:func:`whole_episode_mask`). The
    result has ``traj_format="cat"`` layout: a flat ``[N]`` batch with each
    trajectory contiguous and ending with ``("next", "done")``.

    Rows keep stepping until the last row's kept episodes end; the steps after a
    row's own last kept episode are discarded. Where the base env offers
    ``set_episode_quota`` (:class:`~torchrl_fpo.envs.mujoco.MujocoTaskEnv`), the
    collector sets it to the per-row quota for the batch, so those rows are
    frozen rather than simulated: the batch is the same, its physics cost is
    that of the kept steps.

    Args:
        env: The batched env (with a :class:`SampleEnvVariable`).
        policy: The behaviour policy (it writes ``loc`` / ``scale`` / ``action``).
        batch_size: Steps per batch (at least; whole episodes).
        horizon: Episode length limit of the env.
        lean_policy: Call a :func:`~torchrl_fpo.models.make_actor` policy through
            :class:`~torchrl_fpo.models.GaussianSampler` (the same actions, drawn without a
            distribution object; :func:`~torchrl_fpo.models.sampling_policy`); any other policy
            is called as it is. ``False``: always the policy as it is.
        chunk_steps: Steps per row the collector gathers between checks for
            completeness (default ``ceil(horizon / 10)``). Collection stops at
            the first chunk after which every row's kept episodes have ended,
            so at most ``chunk_steps - 1`` steps per row are simulated beyond
            need (one horizon-sized chunk would waste up to a whole horizon
            whenever an episode is in flight at its end, which early
            terminations make common).
    """

    def __init__(
        self,
        env: TransformedEnv,
        policy,
        batch_size: int,
        horizon: int,
        chunk_steps: int | None = None,
        lean_policy: bool = True,
    ):
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be a positive int, got {batch_size!r}")
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if chunk_steps is None:
            chunk_steps = math.ceil(horizon / 10)
        if not isinstance(chunk_steps, int) or chunk_steps < 1:
            raise ValueError(
                f"chunk_steps must be a positive int (steps per row per collector batch), got {chunk_steps!r}"
            )
        if len(env.batch_size) < 1 or env.batch_size.numel() < 1:
            raise ValueError(f"env must be batched (at least one row), got batch size {tuple(env.batch_size)}")
        self.env = env
        self.num_envs = env.batch_size.numel()  # e.g. a ParallelEnv of batched envs: [workers, rows]
        self.batch_size = batch_size
        self.horizon = horizon
        self.steps_per_row = math.ceil(batch_size / self.num_envs)
        self.chunk_steps = chunk_steps
        self.collector = Collector(
            env,
            sampling_policy(policy) if lean_policy else policy,
            frames_per_batch=self.num_envs * chunk_steps,
            total_frames=-1,
            reset_at_each_iter=False,
            exploration_type=ExplorationType.RANDOM,
            auto_register_policy_transforms=False,
        )
        self._iter = iter(self.collector)
        # an env that can skip the steps the mask would discard (MujocoTaskEnv, MujocoParallelEnv)
        base = getattr(env, "base_env", env)
        self._quota_env = base if supports(base, SupportsEpisodeQuota) else None

    def collect(self) -> TensorDictBase:
        """Resets every row (θ drawn with the sampler's current ψ) and returns a ``[N]`` batch."""
        if self._quota_env is None:
            return self._collect()
        self._quota_env.set_episode_quota(self.steps_per_row)
        try:
            batch = self._collect()
        except BaseException:
            with contextlib.suppress(Exception):  # the first error is the one to see
                self._quota_env.set_episode_quota(None)
            raise
        self._quota_env.set_episode_quota(None)
        return batch

    def _collect(self) -> TensorDictBase:
        self.collector.reset()
        chunks, dones = [], []
        # the last kept episode starts before the quota and lasts at most `horizon` steps
        for _ in range(1 + math.ceil((self.steps_per_row + self.horizon) / self.chunk_steps)):
            chunk = next(self._iter).clone()
            chunks.append(chunk.reshape(self.num_envs, chunk.shape[-1]))  # rows x time
            dones.append(chunks[-1].get(("next", "done")).reshape(self.num_envs, -1))
            mask, complete = whole_episode_mask(torch.cat(dones, 1), self.steps_per_row)
            if complete:
                data = torch.cat(chunks, 1) if len(chunks) > 1 else chunks[0]
                return data[mask]
        raise RuntimeError("an episode outlived the horizon: check that the env truncates at `horizon`")

    def shutdown(self, close_env: bool = True):
        """Stops TorchRL's collector; ``close_env``: also close the env it steps (see :meth:`FPOTrainer.shutdown`)."""
        self.collector.shutdown(close_env=close_env)
