"""Environments: the cliff walker (pure torch) and the MuJoCo tasks (:mod:`torchrl_fpo.envs.mujoco`, imported
only when used; the ``mujoco`` extra); :func:`make_env` builds them by name."""

from torchrl_fpo.envs.cliff_walker import CliffWalkerEnv
from torchrl_fpo.envs.registry import ENV_REGISTRY, EnvSpec, make_base_env, make_env, register_env

__all__ = ["CliffWalkerEnv", "ENV_REGISTRY", "EnvSpec", "make_base_env", "make_env", "register_env"]
