"""A run's config as data: flattening, the differences that decide whether a run resumes, composing the
training config and the resolvers it uses (the migrations of earlier layouts: :mod:`~torchrl_fpo.runs.migrations`)."""

from __future__ import annotations

from typing import Any, Mapping

__all__ = [
    "flatten_config",
    "unflatten_config",
    "config_differences",
    "register_resolvers",
    "compose_train_config",
    "renamed_group_error",
]


def register_resolvers() -> None:
    """Registers the resolvers the training config uses (idempotent): ``first_given`` (the first of its
    arguments that is not null: ``hydra.run.dir`` is ``output_dir`` when one is given, so Hydra writes nothing
    outside it) and ``or_default`` (a multirun job's leaf folder, its other overrides or ``"default"``, so no
    run folder holds another)."""
    from omegaconf import OmegaConf

    OmegaConf.register_new_resolver(
        "first_given", lambda *values: next((v for v in values if v is not None), None), replace=True
    )
    OmegaConf.register_new_resolver("or_default", lambda value: value if value else "default", replace=True)


def compose_train_config(config_dir, overrides: list[str], config_name: str = "train"):
    """The config ``recipes/train.py`` runs with these command-line ``overrides``, composed by Hydra's compose API
    from the config tree at ``config_dir`` (``recipes/config``): a ``DictConfig``, its resolvers registered."""
    from hydra import compose, initialize_config_dir

    register_resolvers()
    with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
        return compose(config_name, overrides=list(overrides))


def renamed_group_error(argv: list[str]) -> str | None:
    """The message for a command line that overrides the retired ``trpo`` config group (split into ``optimizer``
    and ``model``), naming the replacement; ``None`` if no argument does."""
    for arg in argv:
        key = arg.lstrip("+~").split("=", 1)[0]
        if key == "trpo" or key.startswith("trpo."):
            return (
                f"{arg}: the trpo config group is now two: optimizer (trpo, trpo_rllab or ppo; its options as "
                "optimizer.<key>, e.g. optimizer.max_kl) and model (default or rllab; init_log_std, obs_norm, "
                "obs_norm_clip, critic_time as model.<key>). trpo=default is optimizer=trpo model=default, "
                "trpo=rllab is optimizer=trpo_rllab model=rllab"
            )
    return None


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


def config_differences(
    saved: Mapping[str, Any],
    new: Mapping[str, Any],
    ignore: set[str] = frozenset(),
    added: Mapping[str, Any] | None = None,
) -> list[str]:
    """The dotted keys whose values differ between two resolved configs (or exist in one only), minus ``ignore``.

    ``added`` maps keys introduced after ``saved`` was written to the value that means what their absence
    meant (a config written before them reads as having that value), so adding an option does not make
    older runs unresumable."""
    a, b = flatten_config(saved), flatten_config(new)
    for k, v in (added or {}).items():
        a.setdefault(k, v)
    return sorted(k for k in set(a) | set(b) if k not in ignore and (k not in a or k not in b or a[k] != b[k]))
