"""The row backends of :class:`~torchrl_fpo.envs.mujoco.env.MujocoTaskEnv`: a block of rows' gymnasium
envs stepped on threads in the process that holds them (:class:`RowGroup`, with a direct stepper of
:mod:`torchrl_fpo.envs.mujoco.steppers` where one applies), and the forked worker processes that hold
the other blocks (:class:`RowWorker`, :func:`_row_worker`), their actions and results passed through
shared memory (:class:`_SharedRows`)."""

from __future__ import annotations

import multiprocessing as mp
import traceback
import warnings
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from multiprocessing import resource_tracker, shared_memory

import gymnasium as gym
import numpy as np
import torch

from torchrl_fpo.adapters import MujocoModelFields
from torchrl_fpo.envs.mujoco.steppers import BATCH_STEPPERS, DIRECT_STEPPERS

STEPPERS = ("auto", "batch", "direct", "gymnasium")


def _make_stepper(stepper: str, env_id: str, envs: list, num_threads: int):
    """``(stepper object or None, its name)`` for ``stepper`` (one of :data:`STEPPERS`) over ``envs``."""
    kinds = {"batch": BATCH_STEPPERS, "direct": DIRECT_STEPPERS}
    found = {k: next((c for c in classes if c.supports(envs[0])), None) for k, classes in kinds.items()}
    if stepper in kinds and found[stepper] is None:
        raise ValueError(
            f"stepper={stepper!r} supports {[c.env_class.__name__ for c in kinds[stepper]]} "
            f"without rendering, got {type(envs[0]).__name__} for {env_id!r}"
        )
    if stepper == "auto":
        stepper = next((k for k in _AUTO_ORDER if found[k] is not None), "gymnasium")
    if stepper == "gymnasium":
        return None, "gymnasium"
    cls = found[stepper]
    return (cls(envs, num_threads) if cls.owns_threads else cls(envs)), stepper


_AUTO_ORDER = ("batch", "direct")
"""The steppers ``"auto"`` tries, first to last: the batch stepper collected HalfCheetah faster than the direct
one (``benchmarks/collection.py``, ours-1b against ours-1)."""


@contextmanager
def _compile_warnings_as_python(env_id: str):
    """MuJoCo's warnings inside the block, issued as Python warnings (``RuntimeWarning``) once it ends.

    MuJoCo's own handler prints each warning and appends it to ``MUJOCO_LOG.TXT`` in the working directory: one
    line per model compiled, so every env a run builds from an asset with a deprecated attribute (gymnasium's
    HalfCheetah XML sets ``settotalmass``) would leave a file behind. Python's warning filters show such a
    warning once, and a user can silence or raise it. The handler in place before is restored on exit; the
    warnings are issued outside MuJoCo's callback, so a filter that turns them into errors raises here. Warnings
    while stepping (an unstable simulation) keep MuJoCo's handler.
    """
    import mujoco

    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)
    for message in dict.fromkeys(messages):
        warnings.warn(f"MuJoCo, building {env_id}: {message}", RuntimeWarning, stacklevel=3)


class RowGroup:
    """The gymnasium envs of a block of rows, stepped in the process that holds them (local row indices)."""

    def __init__(
        self,
        env_id: str,
        n: int,
        env_kwargs: dict,
        stepper: str,
        num_threads: int,
        fields: tuple[tuple[str, ...], bool] = ((), False),
    ):
        self.env_id = env_id
        with _compile_warnings_as_python(env_id):
            self.envs = [gym.make(env_id, **env_kwargs).unwrapped for _ in range(n)]
        targets, scale = fields
        # one adapter per row: each row's model is its own, with its own nominal values
        self.fields = [MujocoModelFields(list(targets), scale=scale) for _ in range(n)] if targets else None
        self.num_threads = min(num_threads, n)
        self.direct, self.stepper = _make_stepper(stepper, env_id, self.envs, self.num_threads)
        # the calling thread steps rows too: num_threads - 1 helpers (a batch stepper has its own threads)
        own_threads = self.direct is not None and self.direct.owns_threads
        self.pool = ThreadPoolExecutor(self.num_threads - 1) if self.num_threads > 1 and not own_threads else None
        self.obs_dim = self.envs[0].observation_space.shape[0]

    def _map_rows(self, fn, rows: np.ndarray) -> None:
        """``fn(rows)`` on the threads: each thread (the caller's one of them) takes the next row from
        one shared iterator until none is left, so a row whose physics is slow (contacts) holds up
        nobody. Each row is stepped by one thread only and writes only its own slots."""
        if self.pool is None or len(rows) < 2:
            fn(rows)
            return
        shared = iter(rows.tolist())  # next() on a list iterator is atomic under the GIL
        helpers = [self.pool.submit(fn, shared) for _ in range(min(self.num_threads, len(rows)) - 1)]
        try:
            fn(shared)
        finally:  # never leave a helper stepping rows into the next call
            errors = [h.exception() for h in helpers]
        first = next((e for e in errors if e is not None), None)
        if first is not None:
            raise first

    def reset(self, rows: np.ndarray, seeds: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
        """Resets ``rows`` with their seeds, first writing each row's θ (``[len(rows), theta_dim]``) into its
        model where the task has model fields."""
        if self.fields is not None:
            for j, i in enumerate(rows.tolist()):
                self.fields[i](self.envs[i], torch.as_tensor(theta[j]))
        obs = np.stack([self.envs[i].reset(seed=int(s))[0] for i, s in zip(rows.tolist(), seeds.tolist())])
        if self.direct is not None:
            self.direct.load(rows, models_changed=self.fields is not None)
        return obs

    def step(self, rows: np.ndarray, actions: np.ndarray):
        """``(observation, env_reward, env_terminated, x_velocity)`` of ``rows`` (``actions``: every row's)."""
        if self.direct is not None:
            self.direct.step(rows, actions, self._map_rows)
            return self.direct.outcome(rows, actions[rows])
        k = len(rows)
        obs, env_r, v, env_term = np.zeros((k, self.obs_dim)), np.zeros(k), np.zeros(k), np.zeros(k, dtype=bool)
        slot = {i: j for j, i in enumerate(rows.tolist())}

        def step_rows(shared):
            for i in shared:
                j = slot[i]
                obs[j], env_r[j], env_term[j], _, info = self.envs[i].step(actions[i])
                if "x_velocity" not in info:
                    raise ValueError(
                        f"{self.env_id}: the batched MuJoCo env reads the forward velocity from the "
                        f"step's info['x_velocity'], which this env does not report (its info has "
                        f"{sorted(info)}): use a locomotion env (HalfCheetah, Hopper, Walker2d, Ant, "
                        "Swimmer, Humanoid) or wrap yours in a TorchRL GymEnv with SetThetaAtReset"
                    )
                v[j] = info["x_velocity"]

        self._map_rows(step_rows, rows)
        return obs, env_r, env_term, v

    def close(self):
        if self.pool is not None:
            self.pool.shutdown()
        if self.direct is not None:
            self.direct.close()
        for env in self.envs:
            env.close()


class _SharedRows:
    """A worker's rows' actions (in) and step results (out), in one shared-memory block."""

    def __init__(self, n: int, act_dim: int, obs_dim: int, name: str | None = None):
        widths = {"actions": act_dim, "obs": obs_dim, "reward": 1, "terminated": 1, "x_velocity": 1}
        size = 8 * n * sum(widths.values())
        self.owner = name is None
        if self.owner:
            self.shm = shared_memory.SharedMemory(create=True, size=size)
        else:  # attach without registering with the resource tracker: the creator unlinks it
            try:
                self.shm = shared_memory.SharedMemory(name=name, track=False)  # Python >= 3.13
            except TypeError:
                self.shm = shared_memory.SharedMemory(name=name)
                resource_tracker.unregister(self.shm._name, "shared_memory")
        offset = 0
        for key, w in widths.items():
            a = np.ndarray((n, w), dtype=np.float64, buffer=self.shm.buf, offset=offset)
            setattr(self, key, a if w > 1 else a[:, 0])
            offset += 8 * n * w

    def close(self):
        for key in ("actions", "obs", "reward", "terminated", "x_velocity"):
            setattr(self, key, None)  # drop the views before the buffer
        self.shm.close()
        if self.owner:
            self.shm.unlink()


def _row_worker(conn, env_id, n, env_kwargs, stepper, num_threads, shm_name, act_dim, fields, parent_end=None):
    """A worker process: owns the gymnasium envs of its rows, steps and resets them on command.

    It ends when its parent does, however the parent ends: a forked worker closes its copy of the
    parent's end of the pipe, so the parent's death reads as end-of-file here."""
    if parent_end is not None:
        parent_end.close()
    try:
        group = RowGroup(env_id, n, env_kwargs, stepper, num_threads, fields)
        buf = _SharedRows(n, act_dim, group.obs_dim, name=shm_name)
        conn.send(("ok", None))
    except BaseException:
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        try:
            cmd, payload = conn.recv()
        except (EOFError, OSError):  # the parent has gone
            group.close()
            buf.close()
            return
        try:
            if cmd == "step":
                rows = payload
                obs, r, term, v = group.step(rows, buf.actions)
                buf.obs[rows], buf.reward[rows], buf.terminated[rows], buf.x_velocity[rows] = obs, r, term, v
            elif cmd == "reset":
                rows, seeds, theta = payload
                buf.obs[rows] = group.reset(rows, seeds, theta)
            elif cmd == "close":
                group.close()
                buf.close()
                conn.send(("ok", None))
                return
            conn.send(("ok", None))
        except BaseException:
            conn.send(("error", traceback.format_exc()))


class RowWorker:
    """The parent's handle on one worker process and its shared block (rows ``offset ... offset + n - 1``)."""

    def __init__(self, offset, n, env_id, env_kwargs, stepper, num_threads, act_dim, obs_dim, fields):
        self.offset, self.n = offset, n
        self.buf = _SharedRows(n, act_dim, obs_dim)
        fork = "fork" in mp.get_all_start_methods()
        ctx = mp.get_context("fork" if fork else "spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_row_worker,
            daemon=True,
            name=f"MujocoTaskEnv-rows-{offset}",
            args=(
                child,
                env_id,
                n,
                env_kwargs,
                stepper,
                num_threads,
                self.buf.shm.name,
                act_dim,
                fields,
                self.conn if fork else None,
            ),
        )
        self.proc.start()
        child.close()
        self.pending = True  # its start-up report
        try:
            self.wait()
        except BaseException:
            self.close()
            raise

    def send(self, cmd, payload):
        if self.pending:  # one command at a time: a reply left unread would put every later one out of step
            raise RuntimeError("a MujocoTaskEnv worker was sent a command before its last reply was read")
        self.conn.send((cmd, payload))
        self.pending = True

    def wait(self):
        status, info = self.conn.recv()
        self.pending = False
        if status == "error":
            raise RuntimeError(
                f"a MujocoTaskEnv worker process (rows {self.offset}..{self.offset + self.n - 1}) failed:\n{info}"
            )

    def close(self):
        try:
            if self.pending and self.proc.is_alive():
                try:
                    self.wait()
                except RuntimeError:
                    pass  # the reply was an error report: the worker still takes commands
            if self.proc.is_alive():
                self.send("close", None)
                self.wait()
        except (EOFError, OSError, RuntimeError):
            pass
        finally:
            self.proc.join(timeout=5)
            if self.proc.is_alive():
                self.proc.kill()
                self.proc.join()
            self.conn.close()
            self.buf.close()


def check_num_processes(num_processes, rows: int, upper: str, what: str) -> None:
    if not isinstance(num_processes, int) or isinstance(num_processes, bool) or not 1 <= num_processes <= rows:
        raise ValueError(f"num_processes must be an int in [1, {upper}] ({what}), got {num_processes!r}")
