"""Named tasks: each couples a batched base env with its environment variable θ."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from torchrl.envs import EnvBase, TransformedEnv

from torchrl_fpo.envs.cliff_walker import CliffWalkerEnv
from torchrl_fpo.envs.sre import AntSRE, HalfCheetahSRE, StandardTask
from torchrl_fpo.transforms import SampleEnvVariable
from torchrl_fpo.variables import BetaVariable, EnvVariable

__all__ = ["EnvSpec", "ENV_REGISTRY", "register_env", "make_env", "make_base_env"]


@dataclass
class EnvSpec:
    """How to build one task.

    Attributes:
        name: Registry name.
        build: ``build(batch_size, seed, **options) -> EnvBase``, a base env with
            ``batch_size`` rows that accepts ``"theta"`` at reset.
        make_variable: ``make_variable(**options) -> EnvVariable``.
        defaults: Default options (each one can be overridden by keyword).
    """

    name: str
    build: Callable[..., EnvBase]
    make_variable: Callable[..., EnvVariable]
    defaults: dict[str, Any] = field(default_factory=dict)


ENV_REGISTRY: dict[str, EnvSpec] = {}


def register_env(spec: EnvSpec) -> None:
    """Adds a task to :data:`ENV_REGISTRY` (an existing name is replaced)."""
    ENV_REGISTRY[spec.name] = spec


def _cliff_variable(prior_concentration=(2.0, 1.0), psi_low=0.1, psi_high=5.0, **_):
    return BetaVariable(tuple(prior_concentration), psi_low=psi_low, psi_high=psi_high)


def _cliff_build(batch_size, seed, *, fall_reward, horizon, prior_concentration, psi_low, psi_high, **kw):
    var = _cliff_variable(prior_concentration, psi_low, psi_high)
    return CliffWalkerEnv(batch_size, fall_reward=fall_reward, horizon=horizon, variable=var, seed=seed, **kw)


_CLIFF_DEFAULTS = dict(fall_reward=-5000.0, horizon=500, prior_concentration=(2.0, 1.0), psi_low=0.1, psi_high=5.0)
register_env(EnvSpec("cliff_walker", _cliff_build, _cliff_variable, dict(_CLIFF_DEFAULTS)))
register_env(EnvSpec("cliff_walker_nosre", _cliff_build, _cliff_variable, {**_CLIFF_DEFAULTS, "fall_reward": 0.0}))


def _resolve(name: str, options: dict) -> tuple[EnvSpec, dict]:
    if name not in ENV_REGISTRY:
        raise ValueError(f"name must be one of {sorted(ENV_REGISTRY)}, got {name!r}")
    spec = ENV_REGISTRY[name]
    unknown = set(options) - set(spec.defaults)
    if unknown:
        raise ValueError(f"unknown options for env {name!r}: {sorted(unknown)}; accepted: {sorted(spec.defaults)}")
    return spec, {**spec.defaults, **options}


def _half_cheetah_task(bonus, ctrl_weight, tolerance, rare_prob, **_):
    return HalfCheetahSRE(bonus=bonus, ctrl_weight=ctrl_weight, tolerance=tolerance, rare_prob=rare_prob)


def _ant_task(penalty, speed_threshold, rare_prob, **_):
    return AntSRE(penalty=penalty, speed_threshold=speed_threshold, rare_prob=rare_prob)


def _mujoco_builder(task_fn):
    def build(batch_size, seed, *, horizon, num_workers, num_threads, num_processes, **opts):
        from torchrl_fpo.envs.mujoco import make_mujoco_env  # MuJoCo only when a MuJoCo task is built

        return make_mujoco_env(task_fn(**opts), batch_size, num_workers=num_workers, num_threads=num_threads,
                               num_processes=num_processes, horizon=horizon, seed=seed)

    return build


register_env(EnvSpec("half_cheetah_sre", _mujoco_builder(_half_cheetah_task),
                     lambda **o: _half_cheetah_task(**o).variable(),
                     dict(bonus=1000.0, ctrl_weight=0.1, tolerance=0.5, rare_prob=0.02, horizon=500, num_workers=1,
                          num_threads=1, num_processes=1)))
register_env(EnvSpec("ant_sre", _mujoco_builder(_ant_task), lambda **o: _ant_task(**o).variable(),
                     dict(penalty=50_000.0, speed_threshold=2.0, rare_prob=0.05, horizon=500, num_workers=1,
                          num_threads=1, num_processes=1)))


_STANDARD_DEFAULTS = dict(horizon=1000, num_workers=1, num_threads=1, num_processes=1)
register_env(EnvSpec("half_cheetah", _mujoco_builder(lambda **_: StandardTask("HalfCheetah-v5")),
                     lambda **_: StandardTask("HalfCheetah-v5").variable(), dict(_STANDARD_DEFAULTS)))
register_env(EnvSpec("ant", _mujoco_builder(lambda **_: StandardTask("Ant-v5")),
                     lambda **_: StandardTask("Ant-v5").variable(), dict(_STANDARD_DEFAULTS)))


def make_base_env(name: str, batch_size: int = 1, *, seed: int | None = None, **options) -> tuple[EnvBase, EnvVariable]:
    """Builds a task's batched base env (no θ sampler): ``(env, variable)``."""
    spec, opts = _resolve(name, options)
    return spec.build(batch_size, seed, **opts), spec.make_variable(**opts)


def make_env(
    name: str,
    batch_size: int = 1,
    *,
    seed: int | None = None,
    psi=None,
    sampler_seed: int | None = None,
    **options,
) -> tuple[TransformedEnv, EnvVariable]:
    """Builds a task's batched env with a :class:`SampleEnvVariable` on it.

    Args:
        name: A key of :data:`ENV_REGISTRY` (``cliff_walker``, ``cliff_walker_nosre``, ...).
        batch_size: Number of env rows.
        seed: Seed of the base env.
        psi: Initial ψ of the sampler (default: the true ψ).
        sampler_seed: Seed of the sampler's generator (default: ``seed``).
        **options: Task options overriding the registry defaults (e.g. ``fall_reward``).

    Returns:
        ``(env, variable)``.
    """
    base, variable = make_base_env(name, batch_size, seed=seed, **options)
    env = TransformedEnv(base, SampleEnvVariable(variable, psi=psi, seed=seed if sampler_seed is None else sampler_seed))
    return env, variable
