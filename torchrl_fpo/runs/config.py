"""A run's config as data: flattening, the differences that decide whether a run resumes, and the migrations
that bring a config written by an earlier release to today's layout."""

from __future__ import annotations

from typing import Any, Mapping

__all__ = ["flatten_config", "unflatten_config", "upgrade_config", "upgrade_method_name", "config_differences",
           "CONFIG_MOVES", "CONFIG_ADDED", "CONFIG_ADDED_BO"]

def flatten_config(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested config as ``{"a.b.c": value}`` (lists are values)."""
    out: dict[str, Any] = {}
    for k, v in config.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten_config(v, f"{key}."))
        else:
            out[key] = v
    return out


def unflatten_config(flat: Mapping[str, Any]) -> dict[str, Any]:
    """The inverse of :func:`flatten_config`."""
    out: dict[str, Any] = {}
    for key, v in flat.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return out


# The run config's layout changes, oldest first: a run folder written before a change reads as the
# new layout. CONFIG_MOVES maps an old dotted prefix to its new place, applied one after another (so a key
# moved twice ends at its last place); CONFIG_ADDED maps an option added later to the value that reproduces a
# run written without it.
CONFIG_MOVES = {
    "env.trpo": "trpo",                             # TRPO's settings became the `trpo` config group
    "env.policy.init_log_std": "trpo.init_log_std",
    # the `trpo` group split into the policy optimiser's options and the model's construction
    "trpo.init_log_std": "model.init_log_std",
    "trpo.obs_norm": "model.obs_norm",
    "trpo.obs_norm_clip": "model.obs_norm_clip",
    "trpo.critic_time": "model.critic_time",
    "trpo": "optimizer",
}
CONFIG_ADDED = {
    "imports": [],
    "optimizer._target_": "torchrl_fpo.objectives.TRPOLoss",  # every run before the optimizer group was TRPO's
    "optimizer.bootstrap_truncated": True,          # the behaviour before the option existed
    "model.obs_norm": False,
    "model.obs_norm_clip": 10.0,
    "model.critic_time": False,
    "logger.backend": "csv",
    "policy_every": 0,
}
# Options of the BO schedule added later (only a BOSchedule config has them).
CONFIG_ADDED_BO = {
    "method.schedule.psi_search": "multistart",
}
# Options of a surrogate added later, by the surrogate's target (only a config with that surrogate has them).
CONFIG_ADDED_SURROGATE = {
    "torchrl_fpo.bo.surrogates.UCBSurrogate": {"method.schedule.surrogate.output_warp": "none"},
    "torchrl_fpo.bo.surrogates.FITBOSurrogate": {"method.schedule.surrogate.noise_prior_median": 1e-3,
                                                 "method.schedule.surrogate.noise_prior_log_var": 0.1,
                                                 "method.schedule.surrogate.likelihood": "linearised"},
}
_FITBO = "torchrl_fpo.bo.surrogates.FITBOSurrogate"
# FITBO's default likelihood became the warped one (it won on the cliff walker, experiments/cliff_walker_fitbo):
# the FITBO methods named by their likelihood were renamed, and a run saved under an old name reads as today's.
_FITBO_RENAMED = {"fpo_fitbo_s_warped": "fpo_fitbo_s", "fpo_fitbo_a_warped": "fpo_fitbo_a",
                  "fpo_fitbo_s_warped_broad": "fpo_fitbo_s_broad", "fpo_fitbo_a_warped_broad": "fpo_fitbo_a_broad"}
_FITBO_LINEARISED = {"fpo_fitbo_s": "fpo_fitbo_s_linearised", "fpo_fitbo_a": "fpo_fitbo_a_linearised"}


def upgrade_method_name(name: str, config: Mapping[str, Any]) -> str:
    """Today's name of the method a run was saved under (``config``: that run's config, any layout).

    ``fpo_fitbo_s`` / ``fpo_fitbo_a`` saved with the linearised likelihood read as ``*_linearised``, and the
    ``*_warped`` FITBO methods (the default since) as the plain names; every other name comes back unchanged."""
    return _method_name_today(name, _upgrade_bo_schedule(flatten_config(config)))


def _method_name_today(name: str, flat: Mapping[str, Any]) -> str:
    """:func:`upgrade_method_name` on a flat config already in today's BO-schedule layout."""
    if flat.get("method.schedule.surrogate._target_") != _FITBO:
        return name
    if name in _FITBO_LINEARISED and flat.get("method.schedule.surrogate.likelihood", "linearised") == "linearised":
        return _FITBO_LINEARISED[name]
    return _FITBO_RENAMED.get(name, name)


# BOSchedule's options before its surrogates (UCBSurrogate / FITBOSurrogate) became objects of their own:
# the old flat key of method.schedule -> the surrogate's option, per acquisition.
_SURROGATE_OPTIONS = {
    "ucb": ("torchrl_fpo.bo.surrogates.UCBSurrogate",
            {"kappa": "kappa", "per_dimension": "per_dimension", "refit_every": "refit_every",
             "ucb_fit_max_points": "fit_max_points"}),
    "fitbo": ("torchrl_fpo.bo.surrogates.FITBOSurrogate",
              {"fitbo_samples": "num_samples", "fitbo_burn_in": "burn_in", "fitbo_warm_burn_in": "warm_burn_in",
               "fitbo_max_points": "max_points", "fitbo_reference_variance": "reference_variance",
               "fitbo_likelihood": "likelihood", "per_dimension": "per_dimension"}),
}
_SURROGATE_DEFAULTS = {  # what an old config without the option ran with
    "ucb": {"kappa": 2.0, "per_dimension": False, "refit_every": 1, "fit_max_points": None},
    "fitbo": {"num_samples": 20, "burn_in": 300, "warm_burn_in": 10, "max_points": 100, "reference_variance": False,
              "likelihood": "linearised", "per_dimension": False},
}


def _upgrade_bo_schedule(flat: dict[str, Any]) -> dict[str, Any]:
    """An old flat ``method.schedule.acquisition`` / ``fitbo_*`` BOSchedule config as ``method.schedule.surrogate``."""
    prefix = "method.schedule."
    if flat.get(prefix + "_target_") != "torchrl_fpo.schedules.BOSchedule" or prefix + "acquisition" not in flat:
        return flat
    flat = dict(flat)
    acquisition = flat.pop(prefix + "acquisition")
    if acquisition not in _SURROGATE_OPTIONS:
        raise ValueError(f"method.schedule.acquisition must be 'ucb' or 'fitbo' in an old config, got {acquisition!r}")
    target, names = _SURROGATE_OPTIONS[acquisition]
    surrogate = dict(_SURROGATE_DEFAULTS[acquisition])
    old_keys = {k for _, options in _SURROGATE_OPTIONS.values() for k in options}
    for key in old_keys:
        if prefix + key in flat:
            value = flat.pop(prefix + key)
            if key in names:
                surrogate[names[key]] = value
    if acquisition == "fitbo":
        surrogate["seed"] = flat.get(prefix + "seed")
    flat[prefix + "surrogate._target_"] = target
    flat.update({f"{prefix}surrogate.{k}": v for k, v in surrogate.items()})
    return flat


def upgrade_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """A saved run config in today's layout (:data:`CONFIG_MOVES`, the BO schedule's options as its surrogate's,
    then :data:`CONFIG_ADDED`, :data:`CONFIG_ADDED_BO` and :data:`CONFIG_ADDED_SURROGATE` for absent keys, and the
    method under today's name, :func:`upgrade_method_name`).

    A config already in today's layout comes back unchanged."""
    moved = _upgrade_bo_schedule(flatten_config(config))
    for old, new in CONFIG_MOVES.items():
        moved = {new + key[len(old):] if key == old or key.startswith(old + ".") else key: v
                 for key, v in moved.items()}
    for key, v in CONFIG_ADDED.items():
        moved.setdefault(key, v)
    if moved.get("method.schedule._target_") == "torchrl_fpo.schedules.BOSchedule":
        for key, v in CONFIG_ADDED_BO.items():
            moved.setdefault(key, v)
        for key, v in CONFIG_ADDED_SURROGATE.get(moved.get("method.schedule.surrogate._target_"), {}).items():
            moved.setdefault(key, v)
    if isinstance(moved.get("method.name"), str):
        moved["method.name"] = _method_name_today(moved["method.name"], moved)
    return unflatten_config(moved)


def config_differences(saved: Mapping[str, Any], new: Mapping[str, Any], ignore: set[str] = frozenset(),
                       added: Mapping[str, Any] | None = None) -> list[str]:
    """The dotted keys whose values differ between two resolved configs (or exist in one only), minus ``ignore``.

    ``added`` maps keys introduced after ``saved`` was written to the value that means what their absence
    meant (a config written before them reads as having that value), so adding an option does not make
    older runs unresumable."""
    a, b = flatten_config(saved), flatten_config(new)
    for k, v in (added or {}).items():
        a.setdefault(k, v)
    return sorted(k for k in set(a) | set(b) if k not in ignore and (k not in a or k not in b or a[k] != b[k]))
