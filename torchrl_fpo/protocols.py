"""Capabilities an env may declare, and how the library asks for them.

A capability is a method on the env's *class* (so a ``SerialEnv`` / ``ParallelEnv``,
which forward unknown attributes to their workers, is never probed through that
forwarding): :func:`supports` looks it up on ``type(env)``.

- :class:`SupportsNoiseGroups`: rows with the same group id share their randomness
  (common random numbers for :class:`~torchrl_fpo.evaluation.ExpectedReturn`).
- :class:`SupportsEpisodeQuota`: rows past a per-row step quota start no new episode
  (:class:`~torchrl_fpo.trainer.EpisodeBatchCollector` sets it around each batch).

And what the training loop needs of a policy optimiser, whichever it is:
:class:`PolicyOptimizer` (:func:`check_policy_optimizer` names what one lacks).
"""

from __future__ import annotations

from typing import Protocol

import torch

__all__ = ["SupportsNoiseGroups", "SupportsEpisodeQuota", "supports", "SupportsClose", "PolicyOptimizer",
           "check_policy_optimizer", "missing_optimizer_methods"]


class SupportsNoiseGroups(Protocol):
    def set_noise_groups(self, groups: torch.Tensor | None) -> None:
        """Rows with equal ids share initial states and noise; ``None``: independent rows."""


class SupportsEpisodeQuota(Protocol):
    def set_episode_quota(self, quota: int | None) -> None:
        """From now on, rows whose clock reached ``quota`` start no new episode; ``None``: no quota."""


class SupportsClose(Protocol):
    def close(self) -> None:
        """Releases what the object holds (envs, worker processes); the trainer's shutdown calls it."""


def supports(env, capability: type) -> bool:
    """Whether ``env``'s class declares every method of the ``capability`` protocol."""
    if not getattr(capability, "_is_protocol", False):
        raise ValueError(f"capability must be a protocol class (e.g. SupportsNoiseGroups), got {capability!r}")
    methods = [name for name, value in vars(capability).items() if callable(value) and not name.startswith("_")]
    return all(callable(getattr(type(env), name, None)) for name in methods)


class PolicyOptimizer(Protocol):
    """What :class:`~torchrl_fpo.trainer.FPOTrainer`, the batch processors (Enum, EPOpt, OFFER) and the checkpoint
    need of a policy optimiser. :class:`~torchrl_fpo.objectives.TRPOLoss` and
    :class:`~torchrl_fpo.objectives.PPOLoss` are two; any TorchRL ``LossModule`` with these members is a third.

    Per iteration the trainer calls :meth:`compute_advantage` on the whole batch, hands the batch to the
    method's processor (which may weight it, ``"weight"``, or take a subset of its episodes), calls
    :meth:`update_policy` on what the processor returns and :meth:`fit_critic` on the whole batch.

    Attributes:
        actor_network: The policy (a ``ProbabilisticActor``), updated in place.
        critic_network: The value network, in return units (TorchRL's value estimators can use it as it is).
        metrics_columns: The names of the floats :meth:`update_policy` returns, in the order ``metrics.csv``
            writes them.
    """

    actor_network: object
    critic_network: object
    metrics_columns: tuple[str, ...]

    def compute_advantage(self, tensordict): ...  # writes "advantage" and "value_target" in place, returns it

    def policy_advantage(self, tensordict) -> torch.Tensor:
        """The advantages as the policy update weighs them (normalised per batch where the optimiser does)."""

    def action_log_prob(self, tensordict) -> torch.Tensor:
        """log π(a|s) of the batch's actions under the current policy, differentiable in its parameters."""

    def update_policy(self, tensordict, generator: torch.Generator | None = None) -> dict[str, float]:
        """One policy update on the batch (in place), returning :attr:`metrics_columns`."""

    def fit_critic(self, tensordict, generator: torch.Generator | None = None): ...  # a mapping with "loss_critic"

    def state_dict(self): ...

    def load_state_dict(self, state_dict): ...


_OPTIMIZER_METHODS = ("compute_advantage", "policy_advantage", "action_log_prob", "update_policy", "fit_critic",
                      "state_dict", "load_state_dict")


def missing_optimizer_methods(cls: type) -> list[str]:
    """The :class:`PolicyOptimizer` methods class ``cls`` lacks (empty: it has them all)."""
    return [m for m in _OPTIMIZER_METHODS if not callable(getattr(cls, m, None))]


def check_policy_optimizer(obj, name: str = "loss") -> None:
    """Raises ``ValueError`` naming ``name`` and the :class:`PolicyOptimizer` members ``obj`` lacks."""
    missing = missing_optimizer_methods(type(obj))
    missing += [a for a in ("actor_network", "critic_network", "metrics_columns") if not hasattr(obj, a)]
    if missing:
        raise ValueError(f"{name} must be a policy optimiser (torchrl_fpo.protocols.PolicyOptimizer: TRPOLoss, "
                         f"PPOLoss or one of your own); {type(obj).__name__} lacks {', '.join(missing)}")
    cols = obj.metrics_columns
    if not isinstance(cols, tuple) or not all(isinstance(c, str) and c for c in cols) or len(set(cols)) != len(cols):
        raise ValueError(f"{name}.metrics_columns must be a tuple of distinct non-empty names, got {cols!r}")
