"""The batched env: :class:`MujocoTaskEnv` (``batch_size`` gymnasium MuJoCo envs per TorchRL step, with
per-row partial resets, per-row θ and frozen rows), :class:`MujocoParallelEnv` (a ``ParallelEnv`` of them)
and :func:`make_mujoco_env`, which builds one or the other. The rows are stepped by the row backends of
:mod:`torchrl_fpo.envs.mujoco.rows`; the tasks (:class:`~torchrl_fpo.envs.tasks.MujocoTask`) are those of
:mod:`torchrl_fpo.envs.tasks`."""

from __future__ import annotations

from functools import partial

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, ParallelEnv
from torchrl.envs.batched_envs import _dispatch_caller_parallel

from torchrl_fpo.envs.mujoco.rows import STEPPERS, RowGroup, RowWorker, check_num_processes
from torchrl_fpo.envs.tasks import MujocoTask
from torchrl_fpo.protocols import PerThetaDiagnostic
from torchrl_fpo.rng import numpy_rng_state, set_numpy_rng_state
from torchrl_fpo.variables import EnvVariable

__all__ = ["MujocoTaskEnv", "MujocoParallelEnv", "make_mujoco_env"]


class MujocoTaskEnv(EnvBase):
    """``batch_size`` gymnasium MuJoCo envs stepped together as one batched TorchRL env.

    Keys: ``"observation"`` (the gymnasium observation), ``"theta"`` (``theta_dim``
    entries, in the state spec: given at reset, e.g. by
    :class:`~torchrl_fpo.transforms.SampleEnvVariable`; without one, drawn from p(θ);
    written into each row's model fields before its reset where the task has them), ``"step_count"``,
    ``"x_velocity"``, ``"sre_event"`` (the task's rare event on this step: a bonus step, a fragile penalty), and the
    done keys. Episodes are truncated after ``horizon`` steps. Actions are
    clipped to the action space before stepping (the executed action is what
    the control penalty sees); the clipped action is not written back.

    Partial resets reset only the rows in ``"_reset"``, each with a seed drawn
    from the env's generator (so ``set_seed`` fixes every row's initial states).

    Rows that need no physics are *frozen*: not simulated, their step repeating
    the observation and done flags with reward 0. A row freezes when it is
    stepped after its episode ended without a reset (whatever such steps return
    lies past the episode), and, after :meth:`set_episode_quota`, when a reset
    comes once the row's clock has reached the quota (no new episode starts, so
    whole-episode batches do not simulate the steps they would throw away).

    Args:
        task: An :class:`MujocoTask` (``HalfCheetahSRE()``, ``AntSRE()``).
        batch_size: Number of rows (gymnasium envs).
        horizon: Steps before truncation (default 500).
        seed: Seed of the row-seed generator.
        env_kwargs: Passed to ``gymnasium.make``.
        num_threads: Step the rows on this many threads (MuJoCo's ``mj_step``
            releases the GIL, so the physics of different rows runs in parallel).
        num_processes: Split the rows into this many contiguous blocks: this
            process steps the first, each other block lives in a worker process
            (forked at construction, its envs built there) that steps it at the
            same time, with actions and results passed through shared memory.
            The rows' seeds, θ and freezing stay in this process, so the data
            does not depend on ``num_processes`` (tested). ``close()`` stops the
            workers, and ``envs`` holds only this process's rows.
        row_backend: Where the other blocks live: ``"fork"`` (forked processes on
            this host, shared memory) or ``"ray"`` (Ray actors, on this host or any
            host of the Ray cluster this process joined with ``ray.init``; the
            ``ray`` extra). The data is the same either way (tested).
        ray_actor_options: Passed to each Ray actor's ``.options`` (placement, resources).
        stepper: ``"direct"`` (step each row's MuJoCo data directly and compute
            observations and rewards for all rows at once; the same numbers as
            gymnasium's ``step``, at a fraction of its Python cost; HalfCheetah-v5
            and Ant-v5), ``"batch"`` (as direct, but all rows' physics in one
            ``mujoco.batch.Batch`` call per step, on the batch's own
            ``num_threads`` threads; HalfCheetah-v5), ``"gymnasium"`` (call each
            env's ``step``), or ``"auto"``: batch where supported, else direct,
            else gymnasium. ``env.stepper`` names the one in use.
    """

    _batch_locked = True

    # the per-θ figures of an enumeration estimate beside the return and the episode length
    per_theta_diagnostics = (
        PerThetaDiagnostic("v", "x_velocity", "step_mean"),
        PerThetaDiagnostic("events", "sre_event", "episode_sum"),
    )

    def __init__(
        self,
        task: MujocoTask,
        batch_size: int = 1,
        *,
        horizon: int = 500,
        seed: int | None = None,
        env_kwargs: dict | None = None,
        num_threads: int = 1,
        num_processes: int = 1,
        row_backend: str = "fork",
        ray_actor_options: dict | None = None,
        stepper: str = "auto",
        device=None,
    ):
        if not isinstance(task, MujocoTask):
            raise ValueError(f"task must be an MujocoTask, got {type(task).__name__}")
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be a positive int, got {batch_size!r}")
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if not isinstance(num_threads, int) or num_threads < 1:
            raise ValueError(f"num_threads must be a positive int, got {num_threads!r}")
        if stepper not in STEPPERS:
            raise ValueError(f"stepper must be one of {STEPPERS}, got {stepper!r}")
        check_num_processes(num_processes, batch_size, f"batch_size={batch_size}", "rows of this env")
        if row_backend not in ("fork", "ray"):
            raise ValueError(
                f"row_backend must be 'fork' (row processes on this host) or 'ray' (Ray actors), got {row_backend!r}"
            )
        super().__init__(device=device, batch_size=torch.Size([batch_size]))
        self.task = task
        self.horizon = horizon
        self._variable = task.variable()
        kwargs = dict(env_kwargs or {})
        blocks = np.array_split(np.arange(batch_size), num_processes)  # this process steps the first block
        fields = (tuple(task.model_targets), bool(task.model_scale))
        self._local = RowGroup(task.env_id, len(blocks[0]), kwargs, stepper, num_threads, fields)
        self._workers: list = []  # RowWorker (forked) or RayRowWorker handles
        self.row_backend = row_backend
        if row_backend == "ray":
            from torchrl_fpo.envs.mujoco.ray_rows import RayRowWorker  # Ray only when asked for
        self.envs = self._local.envs
        self.stepper = self._local.stepper
        self.num_threads = self._local.num_threads
        self.num_processes = num_processes
        act_dim = self.envs[0].action_space.shape[0]
        try:
            for b in blocks[1:]:
                if row_backend == "ray":
                    self._workers.append(
                        RayRowWorker(
                            int(b[0]),
                            len(b),
                            task.env_id,
                            kwargs,
                            stepper,
                            num_threads,
                            act_dim,
                            self._local.obs_dim,
                            fields,
                            ray_actor_options,
                        )
                    )
                else:
                    self._workers.append(
                        RowWorker(
                            int(b[0]),
                            len(b),
                            task.env_id,
                            kwargs,
                            stepper,
                            num_threads,
                            act_dim,
                            self._local.obs_dim,
                            fields,
                        )
                    )
        except BaseException:
            for w in self._workers:
                w.close()
            self._local.close()
            raise
        space = self.envs[0].action_space
        self._low, self._high = space.low.astype(np.float64), space.high.astype(np.float64)
        self._rng = np.random.default_rng(0 if seed is None else seed)
        self._theta_dim = self._variable.theta_dim
        self._theta = np.zeros((batch_size, self._theta_dim))
        self._count = np.zeros(batch_size, dtype=np.int64)
        self._obs = np.zeros((batch_size, self.envs[0].observation_space.shape[0]), dtype=np.float32)
        self._term = np.zeros(batch_size, dtype=bool)  # the done flags of each row's last step
        self._trunc = np.zeros(batch_size, dtype=bool)
        self._frozen = np.zeros(batch_size, dtype=bool)
        self._quota: int | None = None
        self._clock = 0  # steps since set_episode_quota
        self.simulated_steps = 0  # row-steps whose physics ran (frozen rows excluded)
        self._groups: np.ndarray | None = None
        self._make_specs()

    def _make_specs(self):
        B, f32 = self.batch_size, torch.float32
        obs_dim = self._obs.shape[1]
        act_dim = self._low.shape[0]
        theta = Unbounded(shape=(*B, self._theta_dim), dtype=f32, device=self.device)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*B, obs_dim), dtype=f32, device=self.device),
            theta=theta.clone(),
            step_count=Bounded(0, self.horizon, shape=(*B, 1), dtype=torch.int64, device=self.device),
            x_velocity=Unbounded(shape=(*B, 1), dtype=f32, device=self.device),
            sre_event=Categorical(2, shape=(*B, 1), dtype=torch.bool, device=self.device),
            shape=B,
            device=self.device,
        )
        self.state_spec = Composite(theta=theta.clone(), shape=B, device=self.device)
        self.action_spec = Bounded(
            torch.as_tensor(self._low, dtype=f32).expand(*B, act_dim),
            torch.as_tensor(self._high, dtype=f32).expand(*B, act_dim),
            shape=(*B, act_dim),
            dtype=f32,
            device=self.device,
        )
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=f32, device=self.device)
        flag = Categorical(2, shape=(*B, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=B, device=self.device
        )

    def set_noise_groups(self, groups: torch.Tensor | None) -> None:
        """Rows with the same group id get the same reset seed, hence (MuJoCo being
        deterministic) the same initial state: common random numbers for
        :class:`~torchrl_fpo.evaluation.ExpectedReturn`. ``None``: independent rows."""
        if groups is not None:
            groups = torch.as_tensor(groups)
            n = self.batch_size[0]
            if groups.shape != self.batch_size or groups.dtype not in (torch.int32, torch.int64):
                raise ValueError(
                    f"groups must be an integer tensor of shape {(n,)}, got {groups.dtype} "
                    f"of shape {tuple(groups.shape)}"
                )
            if groups.min() < 0 or groups.max() >= n:
                raise ValueError(f"groups must lie in [0, {n}), got [{int(groups.min())}, {int(groups.max())}]")
            groups = groups.cpu().numpy()
        self._groups = groups

    @property
    def variable(self) -> EnvVariable:
        return self._variable

    def set_episode_quota(self, quota: int | None) -> None:
        """From now on, a row whose clock (steps since this call) has reached
        ``quota`` starts no new episode: its resets leave it frozen until a reset
        that comes after ``set_episode_quota(None)`` or a new quota. Whole-episode
        batches (:class:`~torchrl_fpo.collectors.EpisodeBatchCollector`) call it with
        their per-row quota, so the episodes they keep are the ones they would
        keep without it, and the ones they would discard are not simulated. Rows
        the previous quota froze report ``truncated`` at their next step (not
        simulated), so that they are reset."""
        _check_quota(quota)
        # rows frozen by the previous quota report truncated=True at their next step, so an
        # auto-resetting consumer restarts them (they would otherwise never be done again)
        held = self._frozen & ~(self._term | self._trunc)
        self._trunc[held] = True
        self._quota = quota
        self._clock = 0

    def _set_seed(self, seed: int | None):
        self._rng = np.random.default_rng(seed)

    # -- checkpointing (nn.Module's extra state: part of state_dict / load_state_dict) -----------
    def get_extra_state(self) -> dict:
        """The row-seed generator's state, the noise groups and the simulated-step counter.

        The rows' physics is not saved: every batch and every J-rollout starts by
        resetting all rows with seeds from this generator, so it is all that
        decides the next episodes.
        """
        return {
            "rng": numpy_rng_state(self._rng),
            "noise_groups": None if self._groups is None else torch.as_tensor(self._groups),
            "simulated_steps": int(self.simulated_steps),
        }

    def set_extra_state(self, state: dict) -> None:
        if set(state) != {"rng", "noise_groups", "simulated_steps"}:
            raise ValueError(f"state must hold 'rng', 'noise_groups' and 'simulated_steps', got keys {sorted(state)}")
        set_numpy_rng_state(self._rng, state["rng"])
        self.set_noise_groups(state["noise_groups"])
        self.simulated_steps = int(state["simulated_steps"])

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        n = self.batch_size[0]
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        rows = np.arange(n) if reset is None else np.nonzero(reset.reshape(n).cpu().numpy())[0]
        theta = tensordict.get("theta", None) if tensordict is not None else None
        d = self._theta_dim
        if theta is None:
            theta = self._variable.sample(
                self._variable.true_psi, (n,), generator=torch.Generator().manual_seed(int(self._rng.integers(2**62)))
            ).reshape(n, d)
        else:
            theta = theta.reshape(n, d).cpu()
            self._variable.validate_theta(theta[torch.as_tensor(rows)] if d > 1 else theta[torch.as_tensor(rows), 0])
        # float64 as the variable defines θ (a support value like 0.2, not its float32), for the model fields
        theta_np = (
            self._variable.exact_theta(theta) if d > 1 else self._variable.exact_theta(theta[:, 0])[:, None]
        ).numpy()
        if self._groups is None:
            seeds = self._rng.integers(0, 2**31 - 1, size=len(rows))
        else:
            seeds = self._rng.integers(0, 2**31 - 1, size=int(self._groups.max()) + 1)[self._groups[rows]]
        # past the quota a reset starts no episode (its seed is drawn all the same, so the
        # seeds of the episodes that do start are those they would get without a quota)
        freeze = self._quota is not None and self._clock >= self._quota
        if not freeze and len(rows):
            self._run_rows(rows, "reset", seeds, theta_np[rows])
        self._theta[rows] = theta_np[rows]
        self._count[rows] = 0
        self._frozen[rows] = freeze
        self._term[rows] = self._trunc[rows] = False
        zeros = torch.zeros((n, 1), dtype=torch.bool, device=self.device)
        return TensorDict(
            {
                "observation": torch.as_tensor(self._obs.copy(), device=self.device),
                "theta": torch.as_tensor(self._theta, dtype=torch.float32, device=self.device),
                "step_count": torch.as_tensor(self._count.copy(), device=self.device).unsqueeze(-1),
                "x_velocity": torch.zeros((n, 1), dtype=torch.float32, device=self.device),
                "sre_event": zeros.clone(),
                "done": zeros,
                "terminated": zeros.clone(),
                "truncated": zeros.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _run_rows(self, rows: np.ndarray, cmd: str, arg: np.ndarray, theta: np.ndarray | None = None):
        """Resets (``arg``: their seeds, ``theta``: their θ) or steps (``arg``: every row's action) the given rows,
        each in the process that holds it, the workers' blocks at the same time as this one's. A reset writes the rows'
        observations into ``_obs``; a step returns ``(observation, env_reward, env_terminated, x_velocity)``
        of the rows, in their order."""
        busy = []
        for w in self._workers:
            sel = (rows >= w.offset) & (rows < w.offset + w.n)
            if sel.any():
                local = rows[sel] - w.offset
                if cmd == "step":
                    w.buf.actions[:] = arg[w.offset : w.offset + w.n]
                    w.send("step", local)
                else:
                    w.send("reset", (local, arg[sel], theta[sel]))
                busy.append((w, sel, local))
        mine = rows < len(self.envs)
        k = len(rows)
        obs, env_r, env_term, v = np.zeros((k, self._obs.shape[1])), np.zeros(k), np.zeros(k, bool), np.zeros(k)
        try:
            if cmd == "reset" and mine.any():
                self._obs[rows[mine]] = self._local.reset(rows[mine], arg[mine], theta[mine])
            elif cmd == "step" and mine.any():
                obs[mine], env_r[mine], env_term[mine], v[mine] = self._local.step(rows[mine], arg[: len(self.envs)])
        finally:  # read every reply, whatever failed, so that no worker is left a reply behind
            errors = []
            for w, sel, local in busy:
                try:
                    w.wait()
                except BaseException as e:  # noqa: PERF203
                    errors.append(e)
                    continue
                if cmd == "reset":
                    self._obs[rows[sel]] = w.buf.obs[local]
                else:
                    obs[sel], env_r[sel], v[sel] = w.buf.obs[local], w.buf.reward[local], w.buf.x_velocity[local]
                    env_term[sel] = w.buf.terminated[local] > 0.5
        if errors:
            raise errors[0]
        return None if cmd == "reset" else (obs, env_r, env_term, v)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        return TensorDict(self.step_arrays(tensordict.get("action")), batch_size=self.batch_size, device=self.device)

    def step_arrays(self, action: torch.Tensor) -> dict[str, torch.Tensor]:
        """One step of every row (:class:`~torchrl_fpo.protocols.SupportsStepArrays`): the entries ``_step``
        writes, as a dict of tensors (``_step`` is this dict as a TensorDict). Rows whose episode ended (and
        rows frozen by the quota) are not simulated: their reward is 0 and their state stays."""
        n = self.batch_size[0]
        actions = np.clip(action.cpu().numpy().astype(np.float64), self._low, self._high)
        self._frozen |= self._term | self._trunc  # stepped past its end without a reset
        rows = np.nonzero(~self._frozen)[0]
        reward = np.zeros(n, dtype=np.float32)
        vel = np.zeros(n, dtype=np.float32)
        event = np.zeros(n, dtype=bool)
        if len(rows):
            theta = self._theta[rows] if self._theta_dim > 1 else self._theta[rows, 0]
            obs, env_r, env_term, v = self._run_rows(rows, "step", actions)
            r, term = self.task.reward(theta, v, actions[rows], env_r, env_term)
            self._obs[rows] = obs
            reward[rows], vel[rows], event[rows] = r, v, self.task.event(theta, v)
            self._count[rows] += 1
            self._term[rows] = term
            self._trunc[rows] = (self._count[rows] >= self.horizon) & ~term
            self.simulated_steps += len(rows)
        self._clock += 1
        device = self.device
        t = lambda a: torch.as_tensor(a[:, None], device=device)  # noqa: E731
        return {
            "observation": torch.as_tensor(self._obs.copy(), device=device),
            "theta": torch.as_tensor(self._theta, dtype=torch.float32, device=device),  # what the reward used
            "step_count": t(self._count.copy()),
            "x_velocity": t(vel),
            "sre_event": t(event),
            "reward": t(reward),
            "done": t(self._term | self._trunc),
            "terminated": t(self._term.copy()),
            "truncated": t(self._trunc.copy()),
        }

    def close(self, *, raise_if_closed: bool = True):
        for w in getattr(self, "_workers", []):
            w.close()
        self._workers = []
        if getattr(self, "_local", None) is not None:
            self._local.close()
        super().close(raise_if_closed=raise_if_closed)


def _check_quota(quota) -> None:
    if quota is not None and (not isinstance(quota, int) or isinstance(quota, bool) or quota < 1):
        raise ValueError(f"quota must be a positive int or None, got {quota!r}")


class MujocoParallelEnv(ParallelEnv):
    """A ``ParallelEnv`` of :class:`MujocoTaskEnv` workers that forwards :meth:`set_episode_quota` to each."""

    def set_episode_quota(self, quota: int | None) -> None:
        _check_quota(quota)  # here: a worker's error would only reach this process as a dead pipe
        if self.is_closed:
            raise RuntimeError("set_episode_quota needs the workers started (reset the env first)")
        _dispatch_caller_parallel("set_episode_quota", self)(quota)


def make_mujoco_env(
    task: MujocoTask,
    batch_size: int,
    *,
    num_workers: int = 1,
    num_threads: int = 1,
    num_processes: int = 1,
    horizon: int = 500,
    seed: int | None = None,
    row_backend: str = "fork",
    stepper: str = "auto",
) -> EnvBase:
    """``batch_size`` rows: one :class:`MujocoTaskEnv` (its rows on ``num_threads`` threads in each of
    ``num_processes`` processes), or a :class:`MujocoParallelEnv` of ``num_workers`` of them (batch
    ``[num_workers, batch_size / num_workers]``).

    Which is fastest depends on the task and machine: ``benchmarks/collection.py`` measures the layouts
    (``benchmarks/results/collection.md``, ``docs/performance.md``).
    """
    if not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"num_workers must be a positive int, got {num_workers!r}")
    if batch_size % num_workers:
        raise ValueError(f"batch_size ({batch_size}) must be a multiple of num_workers ({num_workers})")
    if num_workers == 1:
        return MujocoTaskEnv(
            task,
            batch_size,
            horizon=horizon,
            seed=seed,
            num_threads=num_threads,
            num_processes=num_processes,
            row_backend=row_backend,
            stepper=stepper,
        )
    per = batch_size // num_workers
    # checked here: in a worker the error would only reach this process as a dead pipe
    check_num_processes(num_processes, per, str(per), f"the rows of each of the {num_workers} worker envs")
    base_seed = 0 if seed is None else seed
    makers = [
        partial(
            MujocoTaskEnv,
            task,
            per,
            horizon=horizon,
            seed=base_seed + 1000 * w,
            num_threads=num_threads,
            num_processes=num_processes,
            row_backend=row_backend,
            stepper=stepper,
        )
        for w in range(num_workers)
    ]
    return MujocoParallelEnv(num_workers, makers, mp_start_method="fork")
