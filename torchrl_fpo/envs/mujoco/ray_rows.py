"""Row blocks of a :class:`~torchrl_fpo.envs.mujoco.env.MujocoTaskEnv` on Ray actors, on this host or any
host of a Ray cluster (``row_backend="ray"``; the ``ray`` extra).

Each actor holds a block of rows (their gymnasium envs, stepped by the same row group as a forked row
process) and is driven by the env in this process exactly as a forked row process is: a reset sends the
rows' seeds and θ, a step sends the block's actions and returns the rows' observations, rewards,
terminations and velocities. Everything that decides the data stays in this process (the rows' seeds
from the env's generator, θ from the one :class:`~torchrl_fpo.transforms.SampleEnvVariable` of the
trainer, the freezing of rows past their episode or quota, the policy), so a batch collected over Ray
actors is the batch collected in one process (tested), and the policy's weights never need copying.
"""

from __future__ import annotations

import numpy as np

from torchrl_fpo.envs.mujoco.rows import RowGroup

__all__ = ["RayRowWorker"]


class _Rows:
    """A block's actions (in) and step results (out), in this process."""

    def __init__(self, n: int, act_dim: int, obs_dim: int):
        self.actions = np.zeros((n, act_dim))
        self.obs = np.zeros((n, obs_dim))
        self.reward = np.zeros(n)
        self.terminated = np.zeros(n)
        self.x_velocity = np.zeros(n)

    def close(self):
        pass


class _RowActor:
    """The remote side: a row group on a Ray worker."""

    def __init__(self, env_id, n, env_kwargs, stepper, num_threads, fields):
        self.group = RowGroup(env_id, n, env_kwargs, stepper, num_threads, fields)

    def obs_dim(self) -> int:
        return self.group.obs_dim

    def reset(self, rows, seeds, theta):
        return self.group.reset(rows, seeds, theta)

    def step(self, rows, actions):
        return self.group.step(rows, actions)

    def close(self):
        self.group.close()


class RayRowWorker:
    """The env's handle on one Ray actor holding rows ``offset ... offset + n - 1`` (the interface of a forked
    row process: ``send(cmd, payload)``, ``wait()``, ``close()``, and the block's buffers in ``buf``).

    Args:
        actor_options: Passed to the actor's ``.options(...)`` (``num_cpus`` defaults to ``num_threads``;
            e.g. ``{"resources": {"node:10.0.0.2": 0.01}}`` to place it on a given host).
    """

    def __init__(
        self,
        offset,
        n,
        env_id,
        env_kwargs,
        stepper,
        num_threads,
        act_dim,
        obs_dim,
        fields,
        actor_options: dict | None = None,
    ):
        import ray

        if not ray.is_initialized():
            raise RuntimeError(
                "row_backend='ray' needs Ray started in this process: ray.init() (this host) or "
                "ray.init(address='auto') (a running cluster)"
            )
        self.offset, self.n = offset, n
        self.buf = _Rows(n, act_dim, obs_dim)
        options = {"num_cpus": num_threads, **(actor_options or {})}
        self.actor = (
            ray.remote(_RowActor).options(**options).remote(env_id, n, env_kwargs, stepper, num_threads, fields)
        )
        self._pending = None
        try:
            remote_dim = ray.get(self.actor.obs_dim.remote())
        except Exception as err:  # noqa: BLE001 - the actor's own error, reported with its rows
            self.close()
            raise RuntimeError(
                f"a MujocoTaskEnv Ray worker (rows {offset}..{offset + n - 1}) failed to start: {err}"
            ) from err
        if remote_dim != obs_dim:
            self.close()
            raise RuntimeError(
                f"a MujocoTaskEnv Ray worker built observations of size {remote_dim}, this process "
                f"{obs_dim}: the hosts run different gymnasium or MuJoCo versions"
            )

    def send(self, cmd, payload):
        if self._pending is not None:
            raise RuntimeError("a MujocoTaskEnv Ray worker was sent a command before its last reply was read")
        if cmd == "step":
            self._pending = ("step", payload, self.actor.step.remote(payload, self.buf.actions.copy()))
        elif cmd == "reset":
            local, seeds, theta = payload
            self._pending = ("reset", local, self.actor.reset.remote(local, seeds, theta))
        else:
            raise ValueError(f"cmd must be 'step' or 'reset', got {cmd!r}")

    def wait(self):
        import ray

        kind, local, ref = self._pending
        self._pending = None
        try:
            out = ray.get(ref)
        except Exception as err:  # noqa: BLE001 - the actor's error, with its rows
            raise RuntimeError(
                f"a MujocoTaskEnv Ray worker (rows {self.offset}..{self.offset + self.n - 1}) failed:\n{err}"
            ) from err
        if kind == "reset":
            self.buf.obs[local] = out
        else:
            obs, reward, terminated, velocity = out
            self.buf.obs[local], self.buf.reward[local], self.buf.x_velocity[local] = obs, reward, velocity
            self.buf.terminated[local] = terminated

    def close(self):
        import ray

        try:
            if self._pending is not None:
                try:
                    self.wait()
                except RuntimeError:
                    pass
            ray.get(self.actor.close.remote(), timeout=10)
        except Exception:  # noqa: BLE001 - an actor already gone is closed
            pass
        finally:
            ray.kill(self.actor)
