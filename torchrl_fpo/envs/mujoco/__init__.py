"""The MuJoCo SRE tasks as batched TorchRL envs over gymnasium's MuJoCo envs.

The tasks themselves (θ's variable, reward and termination; numpy only) are in
:mod:`torchrl_fpo.envs.tasks` and re-exported here. One :class:`MujocoTaskEnv` steps ``batch_size`` unwrapped gymnasium
envs in a single TorchRL step (the framework's per-step cost is paid once per batch, not
once per env), with its own per-row partial resets and per-row θ, stepping the
rows' MuJoCo data directly (the direct stepper) and skipping the rows whose steps
would be discarded (frozen rows). Its rows can run on threads, on forked row
processes, or as a ``ParallelEnv`` of several such envs (:func:`make_mujoco_env`).
Every row holds its own MuJoCo model, so a task whose θ sets model fields
(:class:`~torchrl_fpo.envs.tasks.ModelFieldTask`: masses, frictions, gears, ...)
gives each row its own physics, written at the row's reset.

The package, one concept per module:

- :mod:`torchrl_fpo.envs.mujoco.env`: :class:`MujocoTaskEnv`, :class:`MujocoParallelEnv` and
  :func:`make_mujoco_env`;
- :mod:`torchrl_fpo.envs.mujoco.rows`: the row backends (a process's block of rows on threads; the forked
  row processes and their shared-memory blocks);
- :mod:`torchrl_fpo.envs.mujoco.steppers`: the direct steppers (HalfCheetah-v5, Ant-v5).
"""

from torchrl_fpo.envs.mujoco.env import MujocoParallelEnv, MujocoTaskEnv, make_mujoco_env
from torchrl_fpo.envs.tasks import AntSRE, HalfCheetahSRE, ModelFieldTask, MujocoTask, StandardTask

__all__ = [
    "MujocoTask",
    "StandardTask",
    "ModelFieldTask",
    "HalfCheetahSRE",
    "AntSRE",
    "MujocoTaskEnv",
    "MujocoParallelEnv",
    "make_mujoco_env",
]
