"""The migrations of a run's config: each step brings a config written before one change of the layout to the
layout after it, so a run folder of any earlier release resumes, reports and compares as today's.

A config carries its layout's version (``config_version``, today :data:`CONFIG_VERSION`); one written before
configs carried it is version 0. :func:`upgrade_config` applies, in order, every step of :data:`MIGRATIONS` newer
than the config's version. A new layout change is one more :class:`Migration` at the end (and
``config_version`` raised in ``recipes/config/train.yaml``), with a test of that step alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping

from torchrl_fpo.runs.config import flatten_config, unflatten_config

__all__ = ["Migration", "MIGRATIONS", "CONFIG_VERSION", "upgrade_config", "upgrade_method_name"]

Flat = dict[str, Any]


def _moved(flat: Flat, moves: Mapping[str, str]) -> Flat:
    """Each dotted prefix of ``moves`` renamed to its new place, one move after another."""
    for old, new in moves.items():
        flat = {new + key[len(old) :] if key == old or key.startswith(old + ".") else key: v for key, v in flat.items()}
    return flat


def _v1_trpo_group(flat: Flat) -> Flat:
    """TRPO's settings moved from the env config into a ``trpo`` group of their own."""
    return _moved(flat, {"env.trpo": "trpo", "env.policy.init_log_std": "trpo.init_log_std"})


# the old flat key of method.schedule -> the surrogate's option, per acquisition, and what an old config without
# the option ran with
_SURROGATE_OPTIONS = {
    "ucb": (
        "torchrl_fpo.bo.surrogates.UCBSurrogate",
        {
            "kappa": "kappa",
            "per_dimension": "per_dimension",
            "refit_every": "refit_every",
            "ucb_fit_max_points": "fit_max_points",
        },
    ),
    "fitbo": (
        "torchrl_fpo.bo.surrogates.FITBOSurrogate",
        {
            "fitbo_samples": "num_samples",
            "fitbo_burn_in": "burn_in",
            "fitbo_warm_burn_in": "warm_burn_in",
            "fitbo_max_points": "max_points",
            "fitbo_reference_variance": "reference_variance",
            "fitbo_likelihood": "likelihood",
            "per_dimension": "per_dimension",
        },
    ),
}
_SURROGATE_DEFAULTS = {
    "ucb": {"kappa": 2.0, "per_dimension": False, "refit_every": 1, "fit_max_points": None},
    "fitbo": {
        "num_samples": 20,
        "burn_in": 300,
        "warm_burn_in": 10,
        "max_points": 100,
        "reference_variance": False,
        "likelihood": "linearised",
        "per_dimension": False,
    },
}


def _v2_surrogate_objects(flat: Flat) -> Flat:
    """BOSchedule's flat ``acquisition`` / ``fitbo_*`` options became a ``surrogate`` object of their own."""
    prefix = "method.schedule."
    if flat.get(prefix + "_target_") != "torchrl_fpo.schedules.BOSchedule" or prefix + "acquisition" not in flat:
        return flat
    flat = dict(flat)
    acquisition = flat.pop(prefix + "acquisition")
    if acquisition not in _SURROGATE_OPTIONS:
        raise ValueError(f"method.schedule.acquisition must be 'ucb' or 'fitbo' in an old config, got {acquisition!r}")
    target, names = _SURROGATE_OPTIONS[acquisition]
    surrogate = dict(_SURROGATE_DEFAULTS[acquisition])
    for key in {k for _, options in _SURROGATE_OPTIONS.values() for k in options}:
        if prefix + key in flat:
            value = flat.pop(prefix + key)
            if key in names:
                surrogate[names[key]] = value
    if acquisition == "fitbo":
        surrogate["seed"] = flat.get(prefix + "seed")
    flat[prefix + "surrogate._target_"] = target
    flat.update({f"{prefix}surrogate.{k}": v for k, v in surrogate.items()})
    return flat


def _v3_optimizer_and_model(flat: Flat) -> Flat:
    """The ``trpo`` group split into the policy optimiser's options (``optimizer``) and the model's construction
    (``model``)."""
    return _moved(
        flat,
        {
            "trpo.init_log_std": "model.init_log_std",
            "trpo.obs_norm": "model.obs_norm",
            "trpo.obs_norm_clip": "model.obs_norm_clip",
            "trpo.critic_time": "model.critic_time",
            "trpo": "optimizer",
        },
    )


# options added before configs carried a version, each with the value that reproduces a run written without it
_ADDED = {
    "imports": [],
    "optimizer._target_": "torchrl_fpo.objectives.TRPOLoss",  # every run before the optimizer group was TRPO's
    "optimizer.bootstrap_truncated": True,
    "model.obs_norm": False,
    "model.obs_norm_clip": 10.0,
    "model.critic_time": False,
    "logger.backend": "csv",
    "policy_every": 0,
}
_ADDED_BO = {"method.schedule.psi_search": "multistart"}  # only a BOSchedule config has them
_ADDED_SURROGATE = {  # only a config with that surrogate has them
    "torchrl_fpo.bo.surrogates.UCBSurrogate": {"method.schedule.surrogate.output_warp": "none"},
    "torchrl_fpo.bo.surrogates.FITBOSurrogate": {
        "method.schedule.surrogate.noise_prior_median": 1e-3,
        "method.schedule.surrogate.noise_prior_log_var": 0.1,
        "method.schedule.surrogate.likelihood": "linearised",
    },
}


def _v4_options_added(flat: Flat) -> Flat:
    """The options added before configs carried a version, absent from a config written before them, set to what
    its run did without them (the TRPO optimiser, bootstrapping at the time limit, no observation normalisation,
    the multi-start ψ search, J unwarped, FITBO's linearised likelihood and the reference's noise prior)."""
    flat = dict(flat)
    for key, v in _ADDED.items():
        flat.setdefault(key, v)
    if flat.get("method.schedule._target_") == "torchrl_fpo.schedules.BOSchedule":
        for key, v in _ADDED_BO.items():
            flat.setdefault(key, v)
        for key, v in _ADDED_SURROGATE.get(flat.get("method.schedule.surrogate._target_"), {}).items():
            flat.setdefault(key, v)
    return flat


_FITBO = "torchrl_fpo.bo.surrogates.FITBOSurrogate"
# FITBO's default likelihood became the warped one (it won on the cliff walker, experiments/cliff_walker_fitbo):
# the FITBO methods named by their likelihood were renamed, and a run saved under an old name reads as today's.
_FITBO_RENAMED = {
    "fpo_fitbo_s_warped": "fpo_fitbo_s",
    "fpo_fitbo_a_warped": "fpo_fitbo_a",
    "fpo_fitbo_s_warped_broad": "fpo_fitbo_s_broad",
    "fpo_fitbo_a_warped_broad": "fpo_fitbo_a_broad",
}
_FITBO_LINEARISED = {"fpo_fitbo_s": "fpo_fitbo_s_linearised", "fpo_fitbo_a": "fpo_fitbo_a_linearised"}


def _fitbo_name_today(name: str, flat: Mapping[str, Any]) -> str:
    if flat.get("method.schedule.surrogate._target_") != _FITBO:
        return name
    if name in _FITBO_LINEARISED and flat.get("method.schedule.surrogate.likelihood", "linearised") == "linearised":
        return _FITBO_LINEARISED[name]
    return _FITBO_RENAMED.get(name, name)


def _v5_fitbo_names(flat: Flat) -> Flat:
    """The FITBO methods renamed when the warped likelihood became the default: ``fpo_fitbo_s`` with the
    linearised likelihood reads as ``fpo_fitbo_s_linearised``, ``fpo_fitbo_s_warped`` as ``fpo_fitbo_s``."""
    if not isinstance(flat.get("method.name"), str):
        return flat
    return {**flat, "method.name": _fitbo_name_today(flat["method.name"], flat)}


# the methods' settings that depend on the task, once in the env config (with their defaults where absent)
_TUNING_MOVES = {
    "env.epopt.epsilon": "tuning.epopt_epsilon",
    "env.epopt.tail": "tuning.epopt_tail",
    "env.ucb_fit_max_points": "tuning.ucb_fit_max_points",
    "env.ucb_refit_every": "tuning.ucb_refit_every",
    "env.bo_psi_search": "tuning.bo_psi_search",
}
_TUNING_DEFAULTS = {
    "tuning.epopt_epsilon": 0.2,
    "tuning.epopt_tail": "lower",
    "tuning.ucb_fit_max_points": None,
    "tuning.ucb_refit_every": 1,
    "tuning.bo_psi_search": "multistart",
}


def _v6_tuning_group(flat: Flat) -> Flat:
    """The methods' settings that depend on the task (EPOpt's ε and tail, the UCB fit's window and refit period,
    the ψ search) left the env config for the ``tuning`` group; a config without them ran with the defaults."""
    flat = {_TUNING_MOVES.get(k, k): v for k, v in flat.items()}
    for key, v in _TUNING_DEFAULTS.items():
        flat.setdefault(key, v)
    return flat


@dataclass(frozen=True)
class Migration:
    """One layout change: ``apply`` takes a flat config of layout ``version − 1`` to layout ``version``."""

    version: int
    change: str
    apply: Callable[[Flat], Flat]


MIGRATIONS: tuple[Migration, ...] = (
    Migration(1, "TRPO's settings in a trpo group", _v1_trpo_group),
    Migration(2, "the BO schedule's surrogate an object of its own", _v2_surrogate_objects),
    Migration(3, "the trpo group split into optimizer and model", _v3_optimizer_and_model),
    Migration(4, "options added before configs carried a version", _v4_options_added),
    Migration(5, "FITBO methods named after the warped likelihood became the default", _v5_fitbo_names),
    Migration(6, "the methods' task-dependent settings in the tuning node, out of the env config", _v6_tuning_group),
)
#: The layout version of a config written today (``config_version`` in ``recipes/config/train.yaml``).
CONFIG_VERSION = MIGRATIONS[-1].version


def _upgrade_flat(flat: Flat) -> Flat:
    version = flat.pop("config_version", 0)
    if isinstance(version, bool) or not isinstance(version, int) or not 0 <= version <= CONFIG_VERSION:
        raise ValueError(
            f"config_version must be an int from 0 to {CONFIG_VERSION} (this release's layout), got "
            f"{version!r}: a config of a later release cannot be read here"
        )
    for migration in MIGRATIONS:
        if migration.version > version:
            flat = migration.apply(flat)
    flat["config_version"] = CONFIG_VERSION
    return flat


def upgrade_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """A saved run config in today's layout: every step of :data:`MIGRATIONS` newer than its ``config_version``
    (absent: 0), in order. A config already in today's layout comes back unchanged.

    Raises:
        ValueError: ``config_version`` is not a version this release knows.
    """
    return unflatten_config(_upgrade_flat(flatten_config(config)))


def upgrade_method_name(name: str, config: Mapping[str, Any]) -> str:
    """Today's name of the method a run was saved under (``config``: that run's config, any layout).

    ``fpo_fitbo_s`` / ``fpo_fitbo_a`` saved with the linearised likelihood read as ``*_linearised``, and the
    ``*_warped`` FITBO methods (the default since) as the plain names; every other name comes back unchanged."""
    return _fitbo_name_today(name, _upgrade_flat(flatten_config(config)))
