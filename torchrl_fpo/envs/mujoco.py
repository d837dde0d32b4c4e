"""The MuJoCo SRE tasks (SPEC §3.2, §3.3) as batched TorchRL envs over gymnasium's MuJoCo envs.

One :class:`MujocoSREEnv` steps ``batch_size`` unwrapped gymnasium envs in a
single TorchRL step (the framework's per-step cost is paid once per batch, not
once per env), with its own per-row partial resets and per-row θ. Run two of
them in a ``ParallelEnv`` to use two cores (:func:`make_mujoco_env`).
"""

from __future__ import annotations

import abc
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, ParallelEnv

from torchrl_fpo.variables import DiscreteVariable

__all__ = ["SRETask", "HalfCheetahSRE", "AntSRE", "MujocoSREEnv", "make_mujoco_env"]


class SRETask(abc.ABC):
    """The θ-dependent part of a task: its variable and how θ changes reward and termination."""

    env_id: str

    @abc.abstractmethod
    def variable(self) -> DiscreteVariable:
        """The task's θ."""

    @abc.abstractmethod
    def reward(self, theta: np.ndarray, info: dict, action: np.ndarray, env_reward: float,
               env_terminated: bool) -> tuple[float, bool]:
        """``(reward, terminated)`` of one transition of one row."""


@dataclass
class HalfCheetahSRE(SRETask):
    """HalfCheetah SRE (SPEC §3.2): θ = target velocity ∈ {2, 4}, p(θ = 4) = 0.02.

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

    def reward(self, theta, info, action, env_reward, env_terminated):
        v = float(info["x_velocity"])
        r = -abs(v - theta) - self.ctrl_weight * float(np.dot(action, action))
        if theta == self.rare_value and abs(v - self.rare_value) < self.tolerance:
            r += self.bonus
        return r, False


@dataclass
class AntSRE(SRETask):
    """Ant SRE (SPEC §3.3): θ ∈ {0, 1}, p(θ = 1) = 0.05 (a "fragile" episode).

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

    def reward(self, theta, info, action, env_reward, env_terminated):
        if theta == 1.0 and float(info["x_velocity"]) > self.speed_threshold:
            return env_reward - self.penalty, True
        return env_reward, env_terminated


class MujocoSREEnv(EnvBase):
    """``batch_size`` gymnasium MuJoCo envs stepped together as one batched TorchRL env.

    Keys: ``"observation"`` (the gymnasium observation), ``"theta"`` (in the state
    spec: given at reset, e.g. by :class:`~torchrl_fpo.transforms.SampleEnvVariable`;
    without one, drawn from p(θ)), ``"step_count"``, ``"x_velocity"``, and the
    done keys. Episodes are truncated after ``horizon`` steps. Actions are
    clipped to the action space before stepping (the executed action is what
    the control penalty sees); the clipped action is not written back.

    Partial resets reset only the rows in ``"_reset"``, each with a seed drawn
    from the env's generator (so ``set_seed`` fixes every row's initial states).

    Args:
        task: An :class:`SRETask` (``HalfCheetahSRE()``, ``AntSRE()``).
        batch_size: Number of rows (gymnasium envs).
        horizon: Steps before truncation (SPEC: 500).
        seed: Seed of the row-seed generator.
        env_kwargs: Passed to ``gymnasium.make``.
        num_threads: Step the rows on this many threads (MuJoCo's ``mj_step``
            releases the GIL, so the physics of different rows runs in parallel).
    """

    _batch_locked = True

    def __init__(self, task: SRETask, batch_size: int = 1, *, horizon: int = 500, seed: int | None = None,
                 env_kwargs: dict | None = None, num_threads: int = 1, device=None):
        if not isinstance(task, SRETask):
            raise ValueError(f"task must be an SRETask, got {type(task).__name__}")
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be a positive int, got {batch_size!r}")
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if not isinstance(num_threads, int) or num_threads < 1:
            raise ValueError(f"num_threads must be a positive int, got {num_threads!r}")
        super().__init__(device=device, batch_size=torch.Size([batch_size]))
        self.num_threads = min(num_threads, batch_size)
        self._pool = ThreadPoolExecutor(self.num_threads) if self.num_threads > 1 else None
        self.task = task
        self.horizon = horizon
        self._variable = task.variable()
        self.envs = [gym.make(task.env_id, **(env_kwargs or {})).unwrapped for _ in range(batch_size)]
        space = self.envs[0].action_space
        self._low, self._high = space.low.astype(np.float64), space.high.astype(np.float64)
        self._rng = np.random.default_rng(0 if seed is None else seed)
        self._theta = np.zeros(batch_size)
        self._count = np.zeros(batch_size, dtype=np.int64)
        self._obs = np.zeros((batch_size, self.envs[0].observation_space.shape[0]), dtype=np.float32)
        self._groups: np.ndarray | None = None
        self._make_specs()

    def _make_specs(self):
        B, f32 = self.batch_size, torch.float32
        obs_dim = self._obs.shape[1]
        act_dim = self._low.shape[0]
        theta = Unbounded(shape=(*B, 1), dtype=f32, device=self.device)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*B, obs_dim), dtype=f32, device=self.device),
            theta=theta.clone(),
            step_count=Bounded(0, self.horizon, shape=(*B, 1), dtype=torch.int64, device=self.device),
            x_velocity=Unbounded(shape=(*B, 1), dtype=f32, device=self.device),
            shape=B, device=self.device,
        )
        self.state_spec = Composite(theta=theta.clone(), shape=B, device=self.device)
        self.action_spec = Bounded(torch.as_tensor(self._low, dtype=f32).expand(*B, act_dim),
                                   torch.as_tensor(self._high, dtype=f32).expand(*B, act_dim),
                                   shape=(*B, act_dim), dtype=f32, device=self.device)
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=f32, device=self.device)
        flag = Categorical(2, shape=(*B, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(),
                                   shape=B, device=self.device)

    def set_noise_groups(self, groups: torch.Tensor | None) -> None:
        """Rows with the same group id get the same reset seed, hence (MuJoCo being
        deterministic) the same initial state: common random numbers for
        :class:`~torchrl_fpo.evaluation.ExpectedReturn`. ``None``: independent rows."""
        if groups is not None:
            groups = torch.as_tensor(groups)
            n = self.batch_size[0]
            if groups.shape != self.batch_size or groups.dtype not in (torch.int32, torch.int64):
                raise ValueError(f"groups must be an integer tensor of shape {(n,)}, got {groups.dtype} "
                                 f"of shape {tuple(groups.shape)}")
            if groups.min() < 0 or groups.max() >= n:
                raise ValueError(f"groups must lie in [0, {n}), got [{int(groups.min())}, {int(groups.max())}]")
            groups = groups.cpu().numpy()
        self._groups = groups

    @property
    def variable(self) -> DiscreteVariable:
        return self._variable

    def _set_seed(self, seed: int | None):
        self._rng = np.random.default_rng(seed)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        n = self.batch_size[0]
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        rows = np.arange(n) if reset is None else np.nonzero(reset.reshape(n).cpu().numpy())[0]
        theta = tensordict.get("theta", None) if tensordict is not None else None
        if theta is None:
            theta_np = self._variable.sample(self._variable.true_psi, (n,),
                                             generator=torch.Generator().manual_seed(
                                                 int(self._rng.integers(2**62)))).reshape(n).numpy()
        else:
            theta_np = theta.reshape(n).cpu().numpy().astype(np.float64)
            vals = self._variable.support.values.numpy()
            if not np.isin(theta_np[rows], vals).all():
                raise ValueError(f"theta must take values in {vals.tolist()}, got {np.unique(theta_np[rows]).tolist()}")
        if self._groups is None:
            seeds = self._rng.integers(0, 2**31 - 1, size=len(rows))
        else:
            seeds = self._rng.integers(0, 2**31 - 1, size=int(self._groups.max()) + 1)[self._groups[rows]]
        for i, s in zip(rows, seeds):
            self._obs[i], _ = self.envs[i].reset(seed=int(s))
            self._theta[i] = theta_np[i]
            self._count[i] = 0
        zeros = torch.zeros((n, 1), dtype=torch.bool, device=self.device)
        return TensorDict({
            "observation": torch.as_tensor(self._obs.copy(), device=self.device),
            "theta": torch.as_tensor(self._theta, dtype=torch.float32, device=self.device).unsqueeze(-1),
            "step_count": torch.as_tensor(self._count.copy(), device=self.device).unsqueeze(-1),
            "x_velocity": torch.zeros((n, 1), dtype=torch.float32, device=self.device),
            "done": zeros, "terminated": zeros.clone(), "truncated": zeros.clone(),
        }, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        n = self.batch_size[0]
        actions = np.clip(tensordict.get("action").cpu().numpy().astype(np.float64), self._low, self._high)
        reward = np.zeros(n, dtype=np.float32)
        term = np.zeros(n, dtype=bool)
        vel = np.zeros(n, dtype=np.float32)

        def step_rows(rows):  # each row's slots are written by one thread only
            for i in rows:
                obs, r, terminated, _, info = self.envs[i].step(actions[i])
                r, terminated = self.task.reward(self._theta[i], info, actions[i], float(r), bool(terminated))
                self._obs[i] = obs
                reward[i], term[i], vel[i] = r, terminated, info["x_velocity"]

        if self._pool is None:
            step_rows(range(n))
        else:
            list(self._pool.map(step_rows, np.array_split(np.arange(n), self.num_threads)))
        self._count += 1
        trunc = (self._count >= self.horizon) & ~term
        t = lambda a: torch.as_tensor(a, device=self.device).unsqueeze(-1)  # noqa: E731
        return TensorDict({
            "observation": torch.as_tensor(self._obs.copy(), device=self.device),
            "theta": torch.as_tensor(self._theta, dtype=torch.float32, device=self.device).unsqueeze(-1),  # what the reward used
            "step_count": t(self._count.copy()),
            "x_velocity": t(vel),
            "reward": t(reward),
            "done": t(term | trunc), "terminated": t(term), "truncated": t(trunc),
        }, batch_size=self.batch_size, device=self.device)

    def close(self, *, raise_if_closed: bool = True):
        if getattr(self, "_pool", None) is not None:
            self._pool.shutdown()
        for env in getattr(self, "envs", []):
            env.close()
        super().close(raise_if_closed=raise_if_closed)


def make_mujoco_env(task: SRETask, batch_size: int, *, num_workers: int = 1, num_threads: int = 1,
                    horizon: int = 500, seed: int | None = None) -> EnvBase:
    """``batch_size`` rows on ``num_workers`` processes × ``num_threads`` threads: one
    :class:`MujocoSREEnv`, or a ``ParallelEnv`` of ``num_workers`` of them (batch
    ``[num_workers, batch_size / num_workers]``).

    Which is fastest depends on the task and machine (``benchmarks/collection.py``).
    On the 2-core reference machine one process with one thread was fastest, or
    within noise of it: two threads measured 1.02× one thread on Ant (where the
    physics dominates) and 0.92× on HalfCheetah, and two ``ParallelEnv`` workers
    lost on both (README, Speed).
    """
    if not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"num_workers must be a positive int, got {num_workers!r}")
    if batch_size % num_workers:
        raise ValueError(f"batch_size ({batch_size}) must be a multiple of num_workers ({num_workers})")
    if num_workers == 1:
        return MujocoSREEnv(task, batch_size, horizon=horizon, seed=seed, num_threads=num_threads)
    per = batch_size // num_workers
    base_seed = 0 if seed is None else seed
    makers = [partial(MujocoSREEnv, task, per, horizon=horizon, seed=base_seed + 1000 * w, num_threads=num_threads)
              for w in range(num_workers)]
    return ParallelEnv(num_workers, makers, mp_start_method="fork")
