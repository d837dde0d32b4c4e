"""Capabilities an env may declare, and how the library asks for them.

A capability is a method on the env's *class* (so a ``SerialEnv`` / ``ParallelEnv``,
which forward unknown attributes to their workers, is never probed through that
forwarding): :func:`supports` looks it up on ``type(env)``.

- :class:`SupportsNoiseGroups`: rows with the same group id share their randomness
  (common random numbers for :class:`~torchrl_fpo.evaluation.ExpectedReturn`).
- :class:`SupportsEpisodeQuota`: rows past a per-row step quota start no new episode
  (:class:`~torchrl_fpo.collectors.EpisodeBatchCollector` sets it around each batch).
- :class:`SupportsStepArrays`: one step of every row, its ``"next"`` entries as plain tensors, without the
  TensorDict round trip of ``env.step`` (:class:`~torchrl_fpo.evaluation.ExpectedReturn`'s rollouts step
  such an env this way).
- ``per_theta_diagnostics``: a class attribute, a tuple of :class:`PerThetaDiagnostic`, the task's own figures
  per θ value beside the return and the episode length (the MuJoCo tasks: forward velocity, rare-event steps);
  :func:`per_theta_diagnostics` reads it.

And what the training loop needs of a policy optimiser, whichever it is:
:class:`PolicyOptimizer` (:func:`check_policy_optimizer` names what one lacks).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch

__all__ = [
    "SupportsNoiseGroups",
    "SupportsEpisodeQuota",
    "SupportsStepArrays",
    "supports",
    "SupportsClose",
    "PolicyOptimizer",
    "check_policy_optimizer",
    "missing_optimizer_methods",
    "PerThetaDiagnostic",
    "per_theta_diagnostics",
]


class SupportsNoiseGroups(Protocol):
    def set_noise_groups(self, groups: torch.Tensor | None) -> None:
        """Rows with equal ids share initial states and noise; ``None``: independent rows."""


class SupportsEpisodeQuota(Protocol):
    def set_episode_quota(self, quota: int | None) -> None:
        """From now on, rows whose clock reached ``quota`` start no new episode; ``None``: no quota."""


class SupportsStepArrays(Protocol):
    def step_arrays(self, action: torch.Tensor) -> dict[str, torch.Tensor]:
        """Steps every row with ``action`` (a ``[*batch, *action_shape]`` tensor) and returns the entries its
        ``_step`` writes under ``"next"``, by name, each a ``[*batch, ...]`` tensor: exactly the values
        ``env.step`` would give (rows whose episode ended are the env's own business, as in ``_step``), so a
        rollout that calls this instead of ``env.step`` is the same rollout. Only for an env whose transforms
        do nothing at a step but what :class:`~torchrl_fpo.transforms.SampleEnvVariable` does."""


class SupportsClose(Protocol):
    def close(self) -> None:
        """Releases what the object holds (envs, worker processes); the trainer's shutdown calls it."""


def supports(env, capability: type) -> bool:
    """Whether ``env``'s class declares every method of the ``capability`` protocol."""
    if not getattr(capability, "_is_protocol", False):
        raise ValueError(f"capability must be a protocol class (e.g. SupportsNoiseGroups), got {capability!r}")
    methods = [name for name, value in vars(capability).items() if callable(value) and not name.startswith("_")]
    return all(callable(getattr(type(env), name, None)) for name in methods)


PER_THETA_REDUCTIONS = ("step_mean", "episode_sum")


@dataclass(frozen=True)
class PerThetaDiagnostic:
    """A figure per θ value that a task's env declares, reported for an enumeration estimate beside the mean
    return and episode length (:meth:`~torchrl_fpo.evaluation.ExpectedReturnResult.per_node`).

    Attributes:
        name: The column's short name: ``"v"`` gives ``v_theta_<tag>``.
        key: The entry each step writes under ``"next"`` (e.g. ``"x_velocity"``), a scalar per row.
        reduce: ``"step_mean"``, the mean over every step of the θ value's episodes, or ``"episode_sum"``, the sum
            over each episode's steps, averaged over its episodes.
    """

    name: str
    key: str
    reduce: str

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"name must be an identifier (the column's prefix), got {self.name!r}")
        if not isinstance(self.key, str) or not self.key:
            raise ValueError(f"key must be the name of a step entry, got {self.key!r}")
        if self.reduce not in PER_THETA_REDUCTIONS:
            raise ValueError(f"reduce must be one of {PER_THETA_REDUCTIONS}, got {self.reduce!r}")


def per_theta_diagnostics(env) -> tuple[PerThetaDiagnostic, ...]:
    """The :class:`PerThetaDiagnostic` tuple ``env``'s class declares (``per_theta_diagnostics``; empty if none).

    Raises:
        ValueError: if the declaration is not a tuple of :class:`PerThetaDiagnostic` with distinct names.
    """
    declared = getattr(type(env), "per_theta_diagnostics", ())
    if not isinstance(declared, tuple) or not all(isinstance(d, PerThetaDiagnostic) for d in declared):
        raise ValueError(
            f"{type(env).__name__}.per_theta_diagnostics must be a tuple of PerThetaDiagnostic, got {declared!r}"
        )
    names = [d.name for d in declared]
    if len(set(names)) != len(names) or {"R", "len"} & set(names):
        raise ValueError(
            f"{type(env).__name__}.per_theta_diagnostics names must be distinct and not R or len, got {names}"
        )
    return declared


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


_OPTIMIZER_METHODS = (
    "compute_advantage",
    "policy_advantage",
    "action_log_prob",
    "update_policy",
    "fit_critic",
    "state_dict",
    "load_state_dict",
)


def missing_optimizer_methods(cls: type) -> list[str]:
    """The :class:`PolicyOptimizer` methods class ``cls`` lacks (empty: it has them all)."""
    return [m for m in _OPTIMIZER_METHODS if not callable(getattr(cls, m, None))]


def check_policy_optimizer(obj, name: str = "loss") -> None:
    """Raises ``ValueError`` naming ``name`` and the :class:`PolicyOptimizer` members ``obj`` lacks."""
    missing = missing_optimizer_methods(type(obj))
    missing += [a for a in ("actor_network", "critic_network", "metrics_columns") if not hasattr(obj, a)]
    if missing:
        raise ValueError(
            f"{name} must be a policy optimiser (torchrl_fpo.protocols.PolicyOptimizer: TRPOLoss, "
            f"PPOLoss or one of your own); {type(obj).__name__} lacks {', '.join(missing)}"
        )
    cols = obj.metrics_columns
    if not isinstance(cols, tuple) or not all(isinstance(c, str) and c for c in cols) or len(set(cols)) != len(cols):
        raise ValueError(f"{name}.metrics_columns must be a tuple of distinct non-empty names, got {cols!r}")
