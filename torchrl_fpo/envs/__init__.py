"""Environments: the cliff walker and (later) the MuJoCo SRE tasks; :func:`make_env` builds them by name."""

from torchrl_fpo.envs.cliff_walker import CliffWalkerEnv
from torchrl_fpo.envs.registry import ENV_REGISTRY, EnvSpec, make_base_env, make_env, register_env

__all__ = ["CliffWalkerEnv", "ENV_REGISTRY", "EnvSpec", "make_base_env", "make_env", "register_env"]
