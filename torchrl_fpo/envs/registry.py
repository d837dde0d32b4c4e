"""Named tasks: each couples a batched base env with its environment variable θ."""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable

from torchrl.envs import EnvBase, TransformedEnv

from torchrl_fpo.envs.cliff_walker import CliffWalkerEnv
from torchrl_fpo.envs.tasks import AntSRE, HalfCheetahSRE, StandardTask
from torchrl_fpo.transforms import SampleEnvVariable
from torchrl_fpo.variables import BetaVariable, EnvVariable

__all__ = ["EnvSpec", "ENV_REGISTRY", "register_env", "mujoco_task", "make_env", "make_base_env", "import_task_modules"]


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

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        for attr, form in (
            ("build", "(batch_size, seed, **options) -> EnvBase"),
            ("make_variable", "(**options) -> EnvVariable"),
        ):
            if not callable(getattr(self, attr)):
                raise ValueError(
                    f"{attr} of task {self.name!r} must be callable {form}, got {type(getattr(self, attr)).__name__}"
                )
        if not isinstance(self.defaults, dict) or not all(isinstance(k, str) for k in self.defaults):
            raise ValueError(
                f"defaults of task {self.name!r} must be a dict of option names to values, got {self.defaults!r}"
            )


ENV_REGISTRY: dict[str, EnvSpec] = {}


def register_env(spec: EnvSpec, *, replace: bool = False) -> None:
    """Adds a task to :data:`ENV_REGISTRY`.

    Raises:
        ValueError: ``spec`` is not an :class:`EnvSpec`, or its name is taken and ``replace`` is false.
    """
    if not isinstance(spec, EnvSpec):
        raise ValueError(f"spec must be an EnvSpec (name, build, make_variable, defaults), got {type(spec).__name__}")
    if spec.name in ENV_REGISTRY and not replace and ENV_REGISTRY[spec.name] is not spec:
        raise ValueError(
            f"a task named {spec.name!r} is registered already: pick another name, or pass replace=True to replace it"
        )
    ENV_REGISTRY[spec.name] = spec


def import_task_modules(modules) -> None:
    """Imports the modules where a user's tasks call :func:`register_env` (the recipes' ``imports`` option).

    Give it names from your own command line or code only: no reader of this package imports a module named
    in a file it reads back (a run folder's ``config.yaml`` or ``summary.json``).

    Raises:
        ValueError: ``modules`` is not a list of module names.
    """
    if modules is None:
        return
    if isinstance(modules, str) or not all(isinstance(m, str) and m for m in modules):
        raise ValueError(f"imports must be a list of module names, got {modules!r}")
    for m in modules:
        importlib.import_module(m)


def check_registered(name: str, where: str, modules=()) -> None:
    """Raises a ``ValueError`` naming ``where`` (a run folder) if task ``name`` is not registered here; ``modules``:
    the modules that run registered its task in (named in the message, not imported)."""
    if name in ENV_REGISTRY:
        return
    hint = (
        f"import the module that registers it first (the run was trained with imports={list(modules)})"
        if modules
        else "register it first (torchrl_fpo.envs.register_env)"
    )
    raise ValueError(
        f"{where} was trained on task {name!r}, which is not registered in this process: {hint}; "
        "nothing named in a run folder is imported for you"
    )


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


def _half_cheetah_task(bonus, ctrl_weight, tolerance, rare_prob):
    return HalfCheetahSRE(bonus=bonus, ctrl_weight=ctrl_weight, tolerance=tolerance, rare_prob=rare_prob)


def _ant_task(penalty, speed_threshold, rare_prob):
    return AntSRE(penalty=penalty, speed_threshold=speed_threshold, rare_prob=rare_prob)


_ROW_OPTIONS = ("horizon", "num_workers", "num_threads", "num_processes", "row_backend", "stepper")  # the batched env's


def mujoco_task(name: str, make_task: Callable[..., Any], **defaults) -> EnvSpec:
    """An :class:`EnvSpec` for a MuJoCo task stepped by the batched MuJoCo env (``MujocoTaskEnv``).

    Args:
        name: The registry name.
        make_task: ``make_task(**task_options) -> MujocoTask`` (a ``ModelFieldTask``, an SRE task, ...).
        **defaults: The task's options with their defaults, and the env's: ``horizon`` (default 1000),
            ``num_workers``, ``num_threads``, ``num_processes`` (default 1 each), ``row_backend``
            (``"fork"``; ``"ray"`` puts the row blocks on Ray actors), ``stepper`` (``"auto"``; see
            :class:`~torchrl_fpo.envs.mujoco.MujocoTaskEnv`).

    Example::

        register_env(mujoco_task("hopper_mass", lambda: ModelFieldTask(
            "Hopper-v5", BetaVariable((2.0, 2.0)), ("body_mass:torso",), scale=True)))
    """
    if not callable(make_task):
        raise ValueError(f"make_task must be callable (**options) -> MujocoTask, got {type(make_task).__name__}")
    options = {
        "horizon": 1000,
        "num_workers": 1,
        "num_threads": 1,
        "num_processes": 1,
        "row_backend": "fork",
        "stepper": "auto",
        **defaults,
    }

    def task(opts):
        return make_task(**{k: v for k, v in opts.items() if k not in _ROW_OPTIONS})

    def build(batch_size, seed, *, horizon, num_workers, num_threads, num_processes, row_backend, stepper, **opts):
        from torchrl_fpo.envs.mujoco import make_mujoco_env  # MuJoCo only when a MuJoCo task is built

        return make_mujoco_env(
            task(opts),
            batch_size,
            num_workers=num_workers,
            num_threads=num_threads,
            num_processes=num_processes,
            horizon=horizon,
            seed=seed,
            row_backend=row_backend,
            stepper=stepper,
        )

    return EnvSpec(name, build, lambda **o: task(o).variable(), options)


register_env(
    mujoco_task(
        "half_cheetah_sre",
        _half_cheetah_task,
        bonus=1000.0,
        ctrl_weight=0.1,
        tolerance=0.5,
        rare_prob=0.02,
        horizon=500,
    )
)
register_env(mujoco_task("ant_sre", _ant_task, penalty=50_000.0, speed_threshold=2.0, rare_prob=0.05, horizon=500))
register_env(mujoco_task("half_cheetah", lambda: StandardTask("HalfCheetah-v5")))
register_env(mujoco_task("ant", lambda: StandardTask("Ant-v5")))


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
    env = TransformedEnv(
        base, SampleEnvVariable(variable, psi=psi, seed=seed if sampler_seed is None else sampler_seed)
    )
    return env, variable
