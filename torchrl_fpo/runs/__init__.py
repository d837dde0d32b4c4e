"""A run folder as a library concept: its lock, its checkpoints, what it leaves (policies, GP data), where it comes
from (provenance) and its config as data (differences, migrations).

- :mod:`~torchrl_fpo.runs.store`: :class:`RunCheckpointer`, rotated atomic checkpoints loaded all or nothing;
- :mod:`~torchrl_fpo.runs.lock`: :class:`RunLock`, one writer per run folder;
- :mod:`~torchrl_fpo.runs.metrics`: :class:`MetricsFile`, the run's ``metrics.csv``;
- :mod:`~torchrl_fpo.runs.artefacts`: saved policies (:func:`load_policy`) and a BO schedule's GP data;
- :mod:`~torchrl_fpo.runs.config`: flattened configs, the differences that decide a resume, composing;
- :mod:`~torchrl_fpo.runs.migrations`: the versioned migrations of earlier config layouts;
- :mod:`~torchrl_fpo.runs.provenance`: the commit, versions and CPU of a result.
"""

from torchrl_fpo.runs.artefacts import (
    BO_DATA_FILE,
    POLICIES_DIR,
    load_bo_data,
    load_policy,
    policy_file,
    policy_iterations,
    read_json_lines,
    save_bo_data,
    save_policy,
)
from torchrl_fpo.runs.config import (
    compose_train_config,
    config_differences,
    flatten_config,
    register_resolvers,
    renamed_group_error,
    unflatten_config,
)
from torchrl_fpo.runs.lock import RunLock, RunLockedError
from torchrl_fpo.runs.metrics import MetricsFile, write_metrics
from torchrl_fpo.runs.migrations import CONFIG_VERSION, MIGRATIONS, Migration, upgrade_config, upgrade_method_name
from torchrl_fpo.runs.provenance import cpu_kind, provenance
from torchrl_fpo.runs.store import PREFIX, CheckpointConfigError, RunCheckpointer, UnsafeFileError, read_component_state

__all__ = [
    "RunCheckpointer",
    "RunLock",
    "RunLockedError",
    "UnsafeFileError",
    "CheckpointConfigError",
    "config_differences",
    "flatten_config",
    "unflatten_config",
    "upgrade_config",
    "upgrade_method_name",
    "CONFIG_VERSION",
    "MIGRATIONS",
    "Migration",
    "register_resolvers",
    "compose_train_config",
    "renamed_group_error",
    "provenance",
    "cpu_kind",
    "read_json_lines",
    "load_policy",
    "read_component_state",
    "save_bo_data",
    "load_bo_data",
    "BO_DATA_FILE",
    "PREFIX",
    "POLICIES_DIR",
    "policy_file",
    "policy_iterations",
    "save_policy",
    "MetricsFile",
    "write_metrics",
]
