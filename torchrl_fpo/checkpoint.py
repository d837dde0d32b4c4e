"""Run state on disk: rotated, atomic checkpoints of every stateful part, a run-folder lock, config checks.

A run is restorable from the ``state_dict()`` of each of its parts
(:meth:`FPOTrainer.checkpoint_components <torchrl_fpo.trainer.FPOTrainer.checkpoint_components>`)
plus the process-global RNGs (TorchRL's :class:`~torchrl.checkpoint.GlobalRNGState`).
:class:`RunCheckpointer` saves them with TorchRL's :class:`~torchrl.checkpoint.Checkpoint`
as one archive per step (written to a temporary name, then renamed: a kill
leaves either the old or the new file, never half of one) and keeps the newest
``keep_last``. Loading is all or nothing: every component's state is read and
checked first, then applied; if any part fails, every component is put back as
it was and the previous checkpoint is tried.

Files read back are data: a checkpoint holds tensors and a JSON schema only,
and an archive with any other entry (a pickle sidecar, a ``torch.save`` payload,
a non-tensor field) is refused with :class:`UnsafeFileError` naming the file
and the entry; ``.pt`` files are read with ``torch.load(..., weights_only=True)``;
no reader imports a module named in a run folder.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import os
import platform
import re
import shutil
import subprocess
import warnings
from pathlib import Path
from typing import Any, Mapping

from torchrl.checkpoint import Checkpoint, CheckpointRotation, GlobalRNGState, StateDictCheckpointAdapter

__all__ = ["RunCheckpointer", "RunLock", "RunLockedError", "UnsafeFileError", "CheckpointConfigError", "config_differences", "flatten_config", "upgrade_config",
           "upgrade_method_name", "CONFIG_MOVES", "CONFIG_ADDED", "CONFIG_ADDED_BO", "provenance",
           "read_json_lines", "load_policy", "read_component_state", "save_bo_data", "load_bo_data", "BO_DATA_FILE",
           "PREFIX", "POLICIES_DIR", "policy_file", "policy_iterations", "save_policy"]

PREFIX = "checkpoint"
_NAME = re.compile(rf"^{PREFIX}-(\d+)\.torchrl$")
POLICIES_DIR = "policies"  # a run's saved policies over training (train.py's policy_every)
_POLICY_NAME = re.compile(r"^iteration_(\d+)\.pt$")


def _checkpoint_path(directory: Path, step: int) -> Path:
    return directory / f"{PREFIX}-{step:012d}.torchrl"


def _checkpoint_steps(directory: Path) -> list[int]:
    """The steps of the checkpoint files in ``directory``, ascending (none if it does not exist)."""
    if not directory.is_dir():
        return []
    return sorted(int(m.group(1)) for p in directory.iterdir() if (m := _NAME.match(p.name)))


class UnsafeFileError(ValueError):
    """A file read back from a run folder holds something only unpickling or importing code could read."""


class CheckpointConfigError(ValueError):
    """A checkpoint was written by a run with another resume-relevant config than the one loading it."""


_TENSOR_ENTRY = re.compile(r"^tensor_\d{8}$")
_TENSORDICT_TYPE = "<class 'tensordict._td.TensorDict'>"
_TENSOR_META_KEYS = {"device", "shape", "dtype", "is_nested"}


def _check_plain_payload(directory: Path, where: str) -> None:
    """Refuses one component's payload (``directory``, as TorchRL's state-dict adapter wrote it) unless it is the
    JSON schema ``state.json`` plus a flat TensorDict of plain tensors (``state/meta.json`` and
    ``state/tensor_<n>.memmap``): any other entry could only be read by unpickling it.

    Raises:
        UnsafeFileError: naming ``where`` (the checkpoint and component) and the entry.
    """
    def refuse(entry: str, why: str):
        raise UnsafeFileError(f"{where}: entry {entry!r} {why}; a checkpoint holds tensors and JSON only, so it is "
                              "not loaded (nothing in it was executed)")

    for p in sorted(directory.rglob("*")):
        rel = p.relative_to(directory).as_posix()
        if p.is_symlink():
            refuse(rel, "is a symbolic link")
        if p.is_dir():
            if rel != "state":
                refuse(rel, "is a folder of its own")
            continue
        ok = rel in ("state.json", "state/meta.json") or (
            rel.startswith("state/") and rel.endswith(".memmap") and _TENSOR_ENTRY.match(rel[6:-7]))
        if not ok:
            refuse(rel, "is not one of the tensor or JSON files")
    try:
        meta = json.loads((directory / "state" / "meta.json").read_text())
    except (OSError, ValueError) as err:
        raise UnsafeFileError(f"{where}: entry 'state/meta.json' is missing or not JSON ({err})") from None
    if not isinstance(meta, dict) or meta.get("_type") != _TENSORDICT_TYPE:
        refuse("state/meta.json", f"describes a {meta.get('_type') if isinstance(meta, dict) else meta!r}, "
                                  "not a plain TensorDict")
    for key, value in meta.items():
        if key in ("shape", "device", "_type"):
            continue
        if not _TENSOR_ENTRY.match(key) or not isinstance(value, dict) or set(value) - _TENSOR_META_KEYS \
                or not (directory / "state" / f"{key}.memmap").is_file():
            refuse(f"state/meta.json:{key}", "is not a plain tensor (a non-tensor field or a nested collection)")


class _PlainStateAdapter(StateDictCheckpointAdapter):
    """TorchRL's state-dict adapter (the same files, the same ``adapter_id``) that loads a component only after
    :func:`_check_plain_payload` passed on it."""

    def __init__(self):
        super().__init__(payload_format="directory")
        self.source = "checkpoint"  # the file being loaded, for the messages

    def load(self, component, path: Path, **kwargs):
        _check_plain_payload(Path(path), f"{self.source}, component {Path(path).name.split('-', 1)[-1]!r}")
        return super().load(component, path, **kwargs)


def _raise_unsafe_cause(err: BaseException) -> None:
    """Re-raises the :class:`UnsafeFileError` behind ``err`` (TorchRL wraps an adapter's error in its own)."""
    cause = err
    while cause is not None and not isinstance(cause, UnsafeFileError):
        cause = cause.__cause__
    if cause is not None:
        raise cause from None


def _config_hash(flat: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(sorted(flat.items()), default=str).encode()).hexdigest()


class RunCheckpointer:
    """Saves and restores a run's components under ``directory``.

    Args:
        directory: Where the checkpoints live (``<run>/checkpoints``).
        components: Name → object with ``state_dict()`` / ``load_state_dict()``.
            ``"rng"`` (the process-global RNGs) is added.
        keep_last: How many checkpoints to keep (older ones are deleted after a save).
        config: The run's resume-relevant config (nested or dotted; JSON values). Each checkpoint then
            carries it and its hash, and :meth:`load_latest` refuses one written under another config.
    """

    def __init__(self, directory: str | os.PathLike, components: Mapping[str, Any], keep_last: int = 2,
                 config: Mapping[str, Any] | None = None):
        if isinstance(keep_last, bool) or not isinstance(keep_last, int) or keep_last < 1:
            raise ValueError(f"keep_last must be an int >= 1, got {keep_last!r}")
        if "rng" in components:
            raise ValueError("components must not use the name 'rng' (the process-global RNGs)")
        for name, c in components.items():
            if not (callable(getattr(c, "state_dict", None)) and callable(getattr(c, "load_state_dict", None))):
                raise ValueError(f"component {name!r} ({type(c).__name__}) has no state_dict / load_state_dict")
        if config is not None and not isinstance(config, Mapping):
            raise ValueError(f"config must be a mapping of the run's resume-relevant options, got "
                             f"{type(config).__name__}")
        self.directory = Path(directory)
        self.keep_last = keep_last
        self.components = {**components, "rng": GlobalRNGState()}
        self._config = None if config is None else flatten_config(config)
        self._config_hash = None if config is None else _config_hash(self._config)
        self._adapter = _PlainStateAdapter()
        self._rotation = CheckpointRotation(self.directory, keep_last=keep_last, prefix=PREFIX)
        self._checkpoint = Checkpoint(format="archive", strict="error")
        for name, c in self.components.items():
            self._checkpoint.register(name, c, adapter=self._adapter)

    def path(self, step: int) -> Path:
        """The file of the checkpoint at ``step``."""
        return _checkpoint_path(self.directory, step)

    def steps(self) -> list[int]:
        """The steps of the checkpoint files present, ascending (whole or not)."""
        return _checkpoint_steps(self.directory)

    def save(self, step: int, metadata: Mapping[str, Any] | None = None) -> Path:
        """Writes the checkpoint of ``step`` atomically, then keeps only the newest ``keep_last`` (TorchRL's
        :class:`~torchrl.checkpoint.CheckpointRotation`)."""
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise ValueError(f"step must be an int >= 0, got {step!r}")
        meta = {"step": step, **(metadata or {})}
        if self._config is not None:
            meta.update(config_hash=self._config_hash, config=self._config)
        return self._rotation.save(self._checkpoint, step=step, metadata=meta)

    def _check_config(self, path: Path, manifest: Mapping[str, Any]) -> None:
        """Refuses a checkpoint whose saved config (read in today's layout) differs from this run's."""
        meta = manifest.get("metadata") or {}
        if self._config is None or "config_hash" not in meta or meta["config_hash"] == self._config_hash:
            return  # no config given, or a checkpoint written before checkpoints carried one
        saved = meta.get("config")
        if not isinstance(saved, Mapping):
            raise CheckpointConfigError(f"checkpoint {path}: its config hash differs from this run's and it holds "
                                        "no config to compare")
        upgraded = flatten_config(upgrade_config(unflatten_config(saved)))
        # options a layout change added (absent from the saved config) count only where this run has them
        keys = set(self._config) | (set(upgraded) & set(saved))
        saved = upgraded
        diffs = sorted(k for k in keys if saved.get(k, "<absent>") != self._config.get(k, "<absent>"))
        if diffs:
            show = ", ".join(f"{k}: {saved.get(k, '<absent>')!r} (checkpoint) vs "
                             f"{self._config.get(k, '<absent>')!r} (this run)" for k in diffs[:10])
            raise CheckpointConfigError(f"checkpoint {path} was written by a run with another config ({show}); it "
                                        "does not belong to this run folder: remove it, or resume with that config")

    def read(self, step: int) -> dict[str, Any]:
        """Every component's saved state at ``step``, read and checked but applied to nothing.

        Raises:
            UnsafeFileError: an entry of the archive is not tensors or JSON (named).
            CheckpointConfigError: the checkpoint was written under another config (keys named).
            Exception: anything else that makes the file unreadable (truncated, corrupt, other components).
        """
        path = self.path(step)
        if path.is_symlink() or path.is_dir():
            raise UnsafeFileError(f"checkpoint {path} is not a plain file (checkpoints are single archives)")
        manifest = Checkpoint.manifest(path)
        self._check_config(path, manifest)
        holders = {name: _StateHolder() for name in self.components}
        reader = Checkpoint(format="archive", strict="error")
        self._adapter.source = f"checkpoint {path}"
        for name, holder in holders.items():
            reader.register(name, holder, adapter=self._adapter)
        try:
            reader.load(path)
        except Exception as err:
            _raise_unsafe_cause(err)
            raise
        return {name: holder.state for name, holder in holders.items()}

    def _apply(self, states: Mapping[str, Any], before: Mapping[str, Any]) -> None:
        """Loads ``states`` into every component; if one fails, puts every component back to ``before``."""
        try:
            for name, component in self.components.items():
                component.load_state_dict(states[name])
        except BaseException:
            for name, component in self.components.items():
                component.load_state_dict(copy.deepcopy(before[name]))
            raise

    def load_latest(self) -> int | None:
        """Restores every component from the newest checkpoint that loads whole; returns its step (``None``: none
        did, and every component is as it was before the call).

        A checkpoint that cannot be read or applied (truncated, corrupt, of other components or shapes) gives a
        ``RuntimeWarning`` naming the file, the components are put back, and the previous one is tried.

        Raises:
            UnsafeFileError: a checkpoint holds an entry that is not tensors or JSON.
            CheckpointConfigError: a checkpoint was written under another config than this run's.
        """
        self.remove_partial_writes()
        steps = self.steps()
        if not steps:
            return None
        before = {name: copy.deepcopy(c.state_dict()) for name, c in self.components.items()}
        for step in reversed(steps):
            path = self.path(step)
            try:
                self._apply(self.read(step), before)
            except (UnsafeFileError, CheckpointConfigError):
                raise
            except Exception as err:  # noqa: BLE001 - any unreadable file: say which, fall back
                warnings.warn(f"checkpoint {path} could not be loaded ({type(err).__name__}: {err}); "
                              "trying the previous one", RuntimeWarning, stacklevel=2)
                continue
            return step
        return None

    def remove_partial_writes(self) -> None:
        """Deletes the temporary files of writes that a kill interrupted."""
        if self.directory.is_dir():
            for p in self.directory.iterdir():
                if p.name.startswith(f".{PREFIX}-"):
                    shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)


class RunLockedError(RuntimeError):
    """Another process is training in the run folder."""


class RunLock:
    """An exclusive lock on a run folder (``<folder>/.lock``, through ``filelock``), held while a process trains
    there; the holder's PID is written to ``<folder>/.lock.owner`` for the message a second process gets.

    The operating system releases it when the process ends, however it ends
    (SIGKILL included), so a stale lock never blocks a resume. A second process
    (or a second lock in the same process) gets :class:`RunLockedError` naming the holder's PID.
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self._lock = None

    def acquire(self) -> "RunLock":
        from filelock import FileLock, Timeout

        self.folder.mkdir(parents=True, exist_ok=True)
        lock = FileLock(self.folder / ".lock", timeout=0, thread_local=False)
        try:
            lock.acquire()
        except Timeout:
            owner = self.folder / ".lock.owner"
            holder = owner.read_text(errors="replace").strip() if owner.is_file() else ""
            raise RunLockedError(f"run folder {self.folder} is in use by another process (PID {holder or 'unknown'}); "
                                 "wait for it to finish or stop it") from None
        (self.folder / ".lock.owner").write_text(f"{os.getpid()}\n")
        self._lock = lock
        return self

    def release(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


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


def _git(root: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def _cpuinfo() -> dict[str, str]:
    """The first CPU's fields of ``/proc/cpuinfo`` (empty where there is none); read once per process."""
    fields: dict[str, str] = {}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return fields
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() and value.strip():
            fields.setdefault(key.strip(), value.strip())
    return fields


def _cpuinfo_field(name: str) -> str | None:
    return _cpuinfo().get(name)


def cpu_kind() -> str:
    """The CPU as far as bit-for-bit results go: its vendor and the vector kernels torch picked on it, e.g.
    ``AuthenticAMD/AVX2`` (``unknown/...`` where ``/proc/cpuinfo`` is not there).

    Two CPUs of one kind run the same MKL and torch kernels; across kinds the last bits of a matrix product can
    differ, and a chaotic env (MuJoCo's contacts) grows that into a visibly different run from the same seed.
    """
    import torch

    return f"{_cpuinfo_field('vendor_id') or 'unknown'}/{torch.backends.cpu.get_cpu_capability()}"


def provenance(root: str | os.PathLike | None = None, extra_packages: tuple[str, ...] = ()) -> dict[str, Any]:
    """Where and with what a run ran: the git commit of ``root`` (and whether its tree had uncommitted
    changes, outputs under ``benchmarks/results/`` and ``experiments/`` aside; ``None`` outside a git
    checkout), the versions of the stack and of ``extra_packages`` (``None``: not installed), Python, the
    platform, the CPU (its architecture, model name, :func:`cpu_kind`) and their number."""
    from importlib import metadata

    versions = {}
    for name in ("torch", "torchrl", "tensordict", "botorch", "gpytorch", "mujoco", "gymnasium", "hydra-core", "numpy",
                 *extra_packages):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    root = Path(root) if root is not None else Path(__file__).resolve().parents[1]
    commit = _git(root, "rev-parse", "HEAD")
    status = (_git(root, "status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)benchmarks/results",
                   ":(exclude)experiments") if commit else None)
    return {
        "git_commit": commit,
        "git_dirty": None if status is None else bool(status),
        "versions": versions,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": platform.processor() or platform.machine(),
        "cpu_model": _cpuinfo_field("model name"),
        "cpu_kind": cpu_kind(),
        "cpu_count": os.cpu_count(),
    }


class _StateHolder:
    """A stand-in component that keeps the state a checkpoint gives it."""

    def __init__(self):
        self.state: dict | None = None

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        self.state = state


def read_component_state(run_dir: str | os.PathLike, name: str) -> tuple[int, dict]:
    """``(step, state)``: the ``state_dict()`` one component (e.g. ``"schedule"``) saved in a run folder's
    newest checkpoint, read without building the run (tensors and JSON only, nothing unpickled).

    Raises:
        FileNotFoundError: ``run_dir`` has no checkpoint.
        KeyError: the checkpoint holds no component ``name``.
    """
    directory = Path(run_dir) / "checkpoints"
    steps = _checkpoint_steps(directory)
    if not steps:
        raise FileNotFoundError(f"run_dir {run_dir} has no checkpoint ({directory}/{PREFIX}-<step>.torchrl)")
    path = _checkpoint_path(directory, steps[-1])
    if path.is_symlink() or path.is_dir():
        raise UnsafeFileError(f"checkpoint {path} is not a plain file (checkpoints are single archives)")
    checkpoint = Checkpoint(format="archive", strict="error")
    holder = _StateHolder()
    adapter = _PlainStateAdapter()
    adapter.source = f"checkpoint {path}"
    checkpoint.register(name, holder, adapter=adapter)
    if name not in checkpoint.manifest(path)["components"]:
        raise KeyError(f"checkpoint {path} holds no component {name!r}")
    try:
        checkpoint.load(path, components=[name])
    except Exception as err:
        _raise_unsafe_cause(err)
        raise
    return steps[-1], holder.state


def read_json_lines(path: str | os.PathLike) -> list[dict]:
    """The records of a JSON-lines file (a truncated last line, from a kill, is skipped)."""
    p = Path(path)
    if not p.exists():
        return []
    out = []
    for line in p.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def policy_file(iteration: int) -> str:
    """The path, relative to the run folder, of the policy saved after update ``iteration`` (``policy_every``)."""
    if isinstance(iteration, bool) or not isinstance(iteration, int) or iteration < 0:
        raise ValueError(f"iteration must be an int >= 0, got {iteration!r}")
    return f"{POLICIES_DIR}/iteration_{iteration:06d}.pt"


def policy_iterations(run_dir: str | os.PathLike) -> list[int]:
    """The iterations, ascending, whose policy a run folder saved (none without a ``policies`` folder)."""
    directory = Path(run_dir) / POLICIES_DIR
    if not directory.is_dir():
        return []
    return sorted(int(m.group(1)) for p in directory.iterdir() if (m := _POLICY_NAME.match(p.name)))


def _torch_save_atomic(obj, path: Path) -> None:
    """``torch.save`` to a temporary name, then a rename: a kill leaves the old file or the new one."""
    import torch

    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def save_policy(actor, path: str | os.PathLike) -> None:
    """Writes ``actor``'s weights (its ``state_dict``, tensors only) to ``path`` atomically, the format
    :func:`load_policy` reads."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _torch_save_atomic(actor.state_dict(), path)


def _load_tensors(path: Path, what: str):
    """``torch.load(path, weights_only=True)``, with a file that is not plain tensors refused by name."""
    import pickle

    import torch

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, AttributeError, ValueError) as err:
        raise UnsafeFileError(f"{path}: not {what} (tensors only, read with weights_only=True): "
                              f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}") from None


def load_policy(run_dir: str | os.PathLike, file: str = "final_policy.pt"):
    """The trained policy of a run folder: the actor its ``config.yaml`` describes, with the weights of ``file``.

    ``policy = load_policy("runs/cliff_walker/fpo_ucb_s/seed0")`` gives a ``ProbabilisticActor`` (reading
    ``"observation"``); the weights are read with ``torch.load(..., weights_only=True)``. ``file=policy_file(n)``
    loads the policy a run saved after update ``n`` (``policy_every``).

    Nothing named in the folder is imported: a run of a task you registered yourself (``register_env``, the
    recipe's ``imports``) loads once your code has imported the module that registers it.

    Raises:
        FileNotFoundError: ``run_dir`` lacks ``config.yaml`` or ``file``.
        ValueError: the run's task is not registered in this process (the modules the run imported are named).
        UnsafeFileError: ``file`` is not a file of tensors.
    """
    import yaml

    from torchrl_fpo.envs import make_env
    from torchrl_fpo.envs.registry import check_registered
    from torchrl_fpo.evaluation import close_env_if_started
    from torchrl_fpo.models import make_models

    run_dir = Path(run_dir)
    for needed in ("config.yaml", file):
        if not (run_dir / needed).is_file():
            raise FileNotFoundError(f"run_dir {run_dir} has no {needed} (a run folder written by recipes/train.py)")
    config = upgrade_config(yaml.safe_load((run_dir / "config.yaml").read_text()))
    task = config["env"]["name"]
    check_registered(task, f"run_dir {run_dir}", config.get("imports") or ())
    options = dict(config["env"]["options"])
    for layout in ("num_workers", "num_threads", "num_processes"):  # one row: one process, one thread
        if layout in options:
            options[layout] = 1
    if "row_backend" in options:
        options["row_backend"] = "fork"
    env, _ = make_env(task, 1, **options)
    try:
        actor, _ = make_models(env, config["model"], config["env"]["policy"])
    finally:
        close_env_if_started(env)  # a user's task on a SerialEnv / ParallelEnv has not started: nothing to close
    state = _load_tensors(run_dir / file, "a policy's weights")
    if not isinstance(state, Mapping):
        raise UnsafeFileError(f"{run_dir / file}: expected a policy's state_dict, got {type(state).__name__}")
    actor.load_state_dict(state)
    return actor


BO_DATA_FILE = "bo_data.pt"


def save_bo_data(run_dir: str | os.PathLike, schedule_state: Mapping[str, Any]) -> Path | None:
    """Writes a BO run's surrogate data (``X``, ``Y``, ``layout``) to ``<run_dir>/bo_data.pt``; ``None`` and no
    file for a schedule without them (Naive, Random, ...).

    ``schedule_state`` is the schedule's ``state_dict()``. The file is a few kilobytes of tensors (read back by
    :func:`load_bo_data`), so a finished run keeps its GP data after its checkpoints are gone.
    """
    import torch

    if "X" not in schedule_state or schedule_state.get("layout") is None:
        return None
    layout = [int(v) for v in schedule_state["layout"]]
    data = {"X": schedule_state["X"].detach().to(torch.float64).cpu(),
            "Y": schedule_state["Y"].detach().to(torch.float64).cpu(),
            "layout": torch.tensor(layout, dtype=torch.int64)}
    path = Path(run_dir) / BO_DATA_FILE
    _torch_save_atomic(data, path)
    return path


def load_bo_data(run_dir: str | os.PathLike) -> dict | None:
    """``{"X", "Y", "layout"}`` of a BO run: from ``<run_dir>/bo_data.pt`` (:func:`save_bo_data`), else from its
    newest checkpoint's schedule state; ``None`` where the run has neither (or its schedule holds no GP data).
    ``layout`` is ``[psi_dim, fingerprint_dim]`` (the columns of
    :class:`~torchrl_fpo.bo.model.FPOInputs`).

    Raises:
        ValueError: ``bo_data.pt`` is not the tensors :func:`save_bo_data` writes (keys, shapes), naming it.
    """
    import torch

    path = Path(run_dir) / BO_DATA_FILE
    if path.is_file():
        data = _load_tensors(path, "GP data")
        if not isinstance(data, dict) or set(data) != {"X", "Y", "layout"}:
            raise ValueError(f"{path}: expected a dict with keys X, Y, layout, got "
                             f"{sorted(data) if isinstance(data, dict) else type(data).__name__}")
        X, Y, layout = data["X"], data["Y"], data["layout"]
        if not all(isinstance(t, torch.Tensor) for t in (X, Y, layout)) or X.dim() != 2 or Y.dim() != 1 \
                or X.shape[0] != Y.shape[0] or layout.shape != (2,):
            raise ValueError(f"{path}: expected X of shape (n, d), Y of shape (n,) and a layout of 2 integers, got "
                             f"{[tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__ for t in (X, Y, layout)]}")
        from torchrl_fpo.bo.model import FPOInputs

        layout = [int(v) for v in layout]
        need = FPOInputs(*layout).dim
        if need != X.shape[1]:
            raise ValueError(f"{path}: X has {X.shape[1]} columns, the layout {layout} needs "
                             f"psi_dim + 1 + 2 * fingerprint_dim = {need}")
        return {"X": X.to(torch.float64), "Y": Y.to(torch.float64), "layout": layout}
    try:
        _, state = read_component_state(run_dir, "schedule")
    except (FileNotFoundError, KeyError):
        return None
    if not isinstance(state, dict) or "X" not in state or state.get("layout") is None:
        return None
    return {"X": state["X"].to(torch.float64), "Y": state["Y"].to(torch.float64),
            "layout": [int(v) for v in state["layout"]]}
