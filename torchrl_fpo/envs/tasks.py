"""The MuJoCo tasks: θ's variable and how θ changes reward, termination and the model (numpy only). The
significant-rare-event tasks (:class:`HalfCheetahSRE`, :class:`AntSRE`), the standard gymnasium tasks
(:class:`StandardTask`, θ constant) and tasks whose θ sets model fields (:class:`ModelFieldTask`).

The MuJoCo env that steps them is :class:`~torchrl_fpo.envs.mujoco.MujocoTaskEnv`; these definitions do not
need MuJoCo, so a task's variable (and the reports over its runs) can be built without it.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from torchrl_fpo.variables import ConstantVariable, DiscreteVariable, EnvVariable

__all__ = ["MujocoTask", "StandardTask", "ModelFieldTask", "HalfCheetahSRE", "AntSRE"]


class MujocoTask(abc.ABC):
    """The θ-dependent part of a task: its variable and how θ changes reward, termination and the model."""

    env_id: str
    #: Model fields each row's θ sets at its reset, one per entry of θ (the syntax of
    #: :class:`~torchrl_fpo.adapters.MujocoModelFields`); empty: θ changes only reward and termination.
    model_targets: tuple[str, ...] = ()
    #: Whether θ multiplies the fields' nominal values (True) or is their value.
    model_scale: bool = False

    @abc.abstractmethod
    def variable(self) -> DiscreteVariable:
        """The task's θ."""

    @abc.abstractmethod
    def reward(
        self,
        theta: np.ndarray,
        x_velocity: np.ndarray,
        action: np.ndarray,
        env_reward: np.ndarray,
        env_terminated: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(reward, terminated)`` of one transition of each of ``n`` rows.

        Args:
            theta, x_velocity, env_reward: ``[n]`` float arrays (θ of the row's episode, the
                torso's forward velocity, the gymnasium env's own reward); θ is ``[n, theta_dim]``
                for a θ of several entries.
            action: The executed (clipped) actions, ``[n, action_dim]``.
            env_terminated: ``[n]`` bool, the gymnasium env's own termination.
        """

    def event(self, theta: np.ndarray, x_velocity: np.ndarray) -> np.ndarray:
        """``[n]`` bool: whether each transition is the significant rare event (a bonus step, a fragile
        penalty), for diagnostics (the env's ``"sre_event"``); none by default."""
        return np.zeros(np.shape(x_velocity), dtype=bool)


@dataclass
class StandardTask(MujocoTask):
    """The gymnasium task itself: its own reward and termination, θ a constant 0 (no rare event).

    ``StandardTask("HalfCheetah-v5")`` and ``StandardTask("Ant-v5")`` are the standard benchmarks,
    stepped by the same batched env as the SRE tasks (directly; another gymnasium MuJoCo task whose
    ``info`` reports ``"x_velocity"`` runs through gymnasium's own ``step``).
    """

    env_id: str = "HalfCheetah-v5"

    def variable(self):
        return ConstantVariable(0.0)

    def reward(self, theta, x_velocity, action, env_reward, env_terminated):
        return np.asarray(env_reward, dtype=np.float64), np.asarray(env_terminated, dtype=bool)


@dataclass
class ModelFieldTask(MujocoTask):
    """A gymnasium MuJoCo task whose θ sets model fields of each row at its reset: a body's mass, a
    geom's friction, an actuator's gear, gravity, ... The task's own reward and termination.

    Each entry of θ goes to one of ``targets`` (``"body_mass:torso"``, ``"geom_friction:foot_geom:0"``,
    ``"opt.gravity:2"``: see :class:`~torchrl_fpo.adapters.MujocoModelFields`), as its value, or with
    ``scale=True`` as a factor of its nominal value. Every row holds its own MuJoCo model, so rows with
    different θ step side by side in one batch; derived constants are refreshed after a mass change.

    Args:
        env_id: The gymnasium id (``"Hopper-v5"``; its ``info`` must report ``"x_velocity"``).
        theta: θ's variable (``theta_dim`` entries, one per target).
        targets: The model fields.
        scale: Multiply the nominal values instead of setting them.

    Example::

        task = ModelFieldTask("HalfCheetah-v5", BetaVariable((2.0, 2.0)), ("body_mass:torso",), scale=True)
        env = MujocoTaskEnv(task, 10)       # θ ∈ [0, 1] scales the torso's mass per row
    """

    env_id: str = "Hopper-v5"
    theta: EnvVariable = None
    targets: tuple[str, ...] = ()
    scale: bool = False

    def __post_init__(self):
        if not isinstance(self.theta, EnvVariable):
            raise ValueError(f"theta must be an EnvVariable, got {type(self.theta).__name__}")
        targets = (self.targets,) if isinstance(self.targets, str) else tuple(self.targets)
        if not targets or not all(isinstance(t, str) and t for t in targets):
            raise ValueError(f"targets must be one or more strings like 'body_mass:torso', got {self.targets!r}")
        if len(targets) != self.theta.theta_dim:
            raise ValueError(
                f"targets must hold one field per entry of θ ({self.theta.theta_dim}), got {list(targets)}"
            )
        if any(t.split(":")[0] == "opt.timestep" for t in targets):
            raise ValueError(
                "targets: 'opt.timestep' cannot vary per row (the env's dt and the batched stepper assume one timestep)"
            )
        self.targets = targets
        self.model_targets = targets
        self.model_scale = bool(self.scale)

    def variable(self):
        return self.theta

    def reward(self, theta, x_velocity, action, env_reward, env_terminated):
        return np.asarray(env_reward, dtype=np.float64), np.asarray(env_terminated, dtype=bool)


@dataclass
class HalfCheetahSRE(MujocoTask):
    """HalfCheetah SRE: θ = target velocity ∈ {2, 4}, p(θ = 4) = 0.02.

    ``r = −|v − θ| − ctrl_weight·‖a‖² + 1[θ = rare_value]·bonus·1[|v − rare_value| < tolerance]``,
    v the forward velocity (``info["x_velocity"]``). No early termination.
    """

    bonus: float = 1000.0
    ctrl_weight: float = 0.1
    tolerance: float = 0.5
    values: tuple[float, float] = (2.0, 4.0)
    rare_prob: float = 0.02
    env_id: str = "HalfCheetah-v5"

    def __post_init__(self):
        if len(self.values) != 2:
            raise ValueError(f"values must be two target velocities (common, rare), got {self.values}")
        if not 0 < self.rare_prob < 1:
            raise ValueError(f"rare_prob must lie in (0, 1), got {self.rare_prob}")
        if self.tolerance <= 0:
            raise ValueError(f"tolerance must be > 0, got {self.tolerance}")

    @property
    def rare_value(self) -> float:
        return float(self.values[1])

    def variable(self):
        return DiscreteVariable(list(self.values), [1 - self.rare_prob, self.rare_prob], rare_index=1)

    def reward(self, theta, x_velocity, action, env_reward, env_terminated):
        v = np.asarray(x_velocity, dtype=np.float64)
        r = -np.abs(v - theta) - self.ctrl_weight * np.sum(np.square(action), axis=-1)
        return r + self.bonus * self.event(theta, v), np.zeros(v.shape, dtype=bool)

    def event(self, theta, x_velocity):
        """A bonus step: θ is the rare target and the velocity is within ``tolerance`` of it."""
        v = np.asarray(x_velocity, dtype=np.float64)
        return (np.asarray(theta) == self.rare_value) & (np.abs(v - self.rare_value) < self.tolerance)


@dataclass
class AntSRE(MujocoTask):
    """Ant SRE: θ ∈ {0, 1}, p(θ = 1) = 0.05 (a "fragile" episode).

    The env's own reward and termination; when θ = 1 and the torso's x velocity
    exceeds ``speed_threshold``, the step gets ``−penalty`` and the episode terminates.
    """

    penalty: float = 50_000.0
    speed_threshold: float = 2.0
    rare_prob: float = 0.05
    env_id: str = "Ant-v5"

    def __post_init__(self):
        if not 0 < self.rare_prob < 1:
            raise ValueError(f"rare_prob must lie in (0, 1), got {self.rare_prob}")

    def variable(self):
        return DiscreteVariable([0.0, 1.0], [1 - self.rare_prob, self.rare_prob], rare_index=1)

    def reward(self, theta, x_velocity, action, env_reward, env_terminated):
        broken = self.event(theta, x_velocity)
        return np.where(broken, np.asarray(env_reward, dtype=np.float64) - self.penalty, env_reward), np.asarray(
            env_terminated, dtype=bool
        ) | broken

    def event(self, theta, x_velocity):
        """The fragile penalty: a fragile episode (θ = 1) faster than ``speed_threshold``."""
        return (np.asarray(theta) == 1.0) & (np.asarray(x_velocity) > self.speed_threshold)
