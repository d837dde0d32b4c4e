"""The direct steppers: a batch's rows stepped straight on their MuJoCo ``(model, data)``, with
gymnasium's observation, reward and termination computed for all rows at once in numpy
(HalfCheetah-v5 and Ant-v5; the same numbers as gymnasium's ``step``), and the batch stepper, which
steps HalfCheetah-v5's rows in one ``mujoco.batch.Batch`` call. Used by the row groups of
:mod:`torchrl_fpo.envs.mujoco.rows`."""

from __future__ import annotations

import abc

import mujoco
import mujoco.batch
import numpy as np
from gymnasium.envs.mujoco import ant_v5, half_cheetah_v5


class _DirectStepper(abc.ABC):
    """Steps the rows of a batch straight on their MuJoCo ``(model, data)``: the
    calls gymnasium's ``MujocoEnv.do_simulation`` makes (``mj_step`` with
    ``nstep=frame_skip``, then ``mj_rnePostConstraint``), with the observation,
    reward and termination of the gymnasium env's ``step`` computed for all rows
    at once in numpy. Reads every weight and option from the unwrapped env, so a
    ``gymnasium.make`` keyword is honoured; the result equals gymnasium's
    ``step`` bit for bit (tests). Only the per-row physics runs row by row, with
    the GIL released inside ``mj_step``, so rows split over threads run in parallel.
    """

    env_class: type
    owns_threads = False
    """True for a stepper that runs the rows on threads of its own (built with ``num_threads``); the direct
    steppers' rows are spread over the row group's threads instead."""

    def __init__(self, envs: list):
        e = envs[0]
        self.models = [env.model for env in envs]
        self.datas = [env.data for env in envs]
        self.frame_skip = int(e.frame_skip)
        self.dt = float(e.dt)
        self.forward_weight = e._forward_reward_weight
        self.ctrl_weight = e._ctrl_cost_weight
        self.exclude_positions = bool(e._exclude_current_positions_from_observation)
        n = len(envs)
        self.qpos = np.zeros((n, e.model.nq))
        self.qvel = np.zeros((n, e.model.nv))
        self.before = np.zeros((n, 2))

    @classmethod
    def supports(cls, env) -> bool:
        return type(env) is cls.env_class and env.render_mode is None

    def step(self, rows: np.ndarray, actions: np.ndarray, map_rows) -> None:
        """Advances ``rows`` by one env step each (``actions``: every row's), their physics spread over
        threads by ``map_rows(fn, rows)``, which runs ``fn`` on iterators sharing ``rows``."""
        map_rows(lambda shared: self.step_rows(shared, actions), rows)

    def load(self, rows: np.ndarray, models_changed: bool) -> None:
        """Called after the gymnasium envs of ``rows`` were reset (``models_changed``: their models may
        have been written to). The direct steppers read each env's data in place: nothing to do."""

    def close(self) -> None:
        """Releases what the stepper holds beyond the envs."""

    def step_rows(self, rows, actions: np.ndarray) -> None:
        """Advances the rows ``rows`` yields (an iterable shared between threads) by one env
        step each; fills their slots of the per-row buffers."""
        for i in rows:
            d = self.datas[i]
            self._record_before(i, d)
            d.ctrl[:] = actions[i]
            mujoco.mj_step(self.models[i], d, nstep=self.frame_skip)
            mujoco.mj_rnePostConstraint(self.models[i], d)
            self.qpos[i] = d.qpos
            self.qvel[i] = d.qvel
            self._record_after(i, d)

    @abc.abstractmethod
    def _record_before(self, i, d): ...

    @abc.abstractmethod
    def _record_after(self, i, d): ...

    @abc.abstractmethod
    def outcome(self, rows: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(observation, env_reward, env_terminated, x_velocity)`` of ``rows`` after :meth:`step_rows`."""


class _DirectHalfCheetah(_DirectStepper):
    env_class = half_cheetah_v5.HalfCheetahEnv

    def _record_before(self, i, d):
        self.before[i, 0] = d.qpos[0]

    def _record_after(self, i, d):
        pass

    def outcome(self, rows, actions):
        qpos, qvel = self.qpos[rows], self.qvel[rows]
        x_velocity = (qpos[:, 0] - self.before[rows, 0]) / self.dt
        reward = self.forward_weight * x_velocity - self.ctrl_weight * np.sum(np.square(actions), axis=1)
        obs = np.concatenate((qpos[:, 1:] if self.exclude_positions else qpos, qvel), axis=1)
        return obs, reward, np.zeros(len(rows), dtype=bool), x_velocity


class _DirectAnt(_DirectStepper):
    env_class = ant_v5.AntEnv

    def __init__(self, envs):
        super().__init__(envs)
        e = envs[0]
        self.body = e.data.body(e._main_body).id
        self.contact_weight = e._contact_cost_weight
        self.healthy_reward = e._healthy_reward
        self.terminate_when_unhealthy = bool(e._terminate_when_unhealthy)
        self.z_range = e._healthy_z_range
        self.force_range = e._contact_force_range
        self.include_cfrc = bool(e._include_cfrc_ext_in_observation)
        self.after = np.zeros((len(envs), 2))
        self.cfrc = np.zeros((len(envs), e.model.nbody, 6))

    def _record_before(self, i, d):
        self.before[i] = d.xpos[self.body, :2]

    def _record_after(self, i, d):
        self.after[i] = d.xpos[self.body, :2]
        self.cfrc[i] = d.cfrc_ext

    def outcome(self, rows, actions):
        n = len(rows)
        qpos, qvel = self.qpos[rows], self.qvel[rows]
        xy_velocity = (self.after[rows] - self.before[rows]) / self.dt
        x_velocity = xy_velocity[:, 0]
        forces = np.clip(self.cfrc[rows], *self.force_range)
        z = qpos[:, 2]
        healthy = np.isfinite(qpos).all(1) & np.isfinite(qvel).all(1) & (self.z_range[0] <= z) & (z <= self.z_range[1])
        rewards = x_velocity * self.forward_weight + healthy * self.healthy_reward
        costs = self.ctrl_weight * np.sum(np.square(actions), axis=1) + self.contact_weight * np.sum(
            np.square(forces).reshape(n, -1), axis=1
        )
        parts = [qpos[:, 2:] if self.exclude_positions else qpos, qvel]
        if self.include_cfrc:
            parts.append(forces[:, 1:].reshape(n, -1))
        return np.concatenate(parts, axis=1), rewards - costs, ~healthy & self.terminate_when_unhealthy, x_velocity


class _BatchHalfCheetah(_DirectHalfCheetah):
    """HalfCheetah-v5's rows stepped in one ``mujoco.batch.Batch`` call per env step, on
    ``num_threads`` of the batch's own threads, with the GIL released throughout.

    Each row runs on its gymnasium env's own model (``Batch.set_models``), so per-row model
    fields written into it (θ) are honoured. A row's state lives in the batch between resets:
    after gymnasium resets a row's env (its ``reset`` sets the data up), :meth:`load` copies that
    data's whole integration state (``mjSTATE_INTEGRATION``) into the batch's row, and from then
    on the row is stepped there and the env's own ``data`` is left as it was at the reset. The
    batch runs the same ``mj_step`` calls on the same state as a loop over the rows' data, so the
    results equal gymnasium's ``step`` bit for bit (tests). HalfCheetah needs nothing
    ``mj_rnePostConstraint`` computes (its observation is ``qpos`` / ``qvel``), which is why the
    batch applies here and not to Ant, whose observation holds ``cfrc_ext``.
    """

    _SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
    owns_threads = True

    def __init__(self, envs: list, num_threads: int = 1):
        super().__init__(envs)
        self.batch = mujoco.batch.Batch(envs[0].model, len(envs), nthread=num_threads)
        self.batch.set_models(self.models)
        if self.batch.state.shape[1] != mujoco.mj_stateSize(self.models[0], self._SPEC):
            raise RuntimeError(
                f"mujoco.batch.Batch's state rows hold {self.batch.state.shape[1]} numbers, "
                f"mjSTATE_INTEGRATION {mujoco.mj_stateSize(self.models[0], self._SPEC)}"
            )
        self.batch_qpos = self.batch.bind("qpos")
        self.batch_qvel = self.batch.bind("qvel")
        self.batch_ctrl = self.batch.bind("ctrl")
        self.load(np.arange(len(envs)), models_changed=False)

    def load(self, rows, models_changed):
        if models_changed:  # the batch reads each model's fields at the next call only after being told
            self.batch.set_models(self.models)
        for i in rows.tolist():
            mujoco.mj_getState(self.models[i], self.datas[i], self.batch.state[i], self._SPEC)

    def step(self, rows, actions, map_rows):
        self.before[rows, 0] = self.batch_qpos[rows, 0]
        self.batch_ctrl[rows] = actions[rows]
        self.batch.step(rows, nstep=self.frame_skip)  # raises mujoco.batch.SimulationError naming failed rows
        self.qpos[rows] = self.batch_qpos[rows]
        self.qvel[rows] = self.batch_qvel[rows]

    def close(self):
        self.batch = None


# the steppers by kind, each tried in order for a task's gymnasium env (its `supports`)
DIRECT_STEPPERS = (_DirectHalfCheetah, _DirectAnt)
BATCH_STEPPERS = (_BatchHalfCheetah,)
