"""Run state on disk: rotated, atomic checkpoints of every stateful part, a run-folder lock, config checks.

A run is restorable from the ``state_dict()`` of each of its parts
(:meth:`FPOTrainer.checkpoint_components <torchrl_fpo.trainer.FPOTrainer.checkpoint_components>`)
plus the process-global RNGs (TorchRL's :class:`~torchrl.checkpoint.GlobalRNGState`).
:class:`RunCheckpointer` saves them with TorchRL's :class:`~torchrl.checkpoint.Checkpoint`
as one archive per step (written to a temporary name, then renamed: a kill
leaves either the old or the new file, never half of one), keeps the newest
``keep_last``, and loads the newest one that reads back whole, warning about and
skipping any that do not. State is stored as tensors plus a JSON schema (no
pickle); nothing read back is executed.
"""

from __future__ import annotations

import fcntl
import functools
import json
import os
import platform
import re
import shutil
import subprocess
import warnings
from pathlib import Path
from typing import Any, Mapping

from torchrl.checkpoint import Checkpoint, GlobalRNGState, StateDictCheckpointAdapter

__all__ = ["RunCheckpointer", "RunLock", "RunLockedError", "config_differences", "flatten_config", "upgrade_config",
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


class RunCheckpointer:
    """Saves and restores a run's components under ``directory``.

    Args:
        directory: Where the checkpoints live (``<run>/checkpoints``).
        components: Name → object with ``state_dict()`` / ``load_state_dict()``.
            ``"rng"`` (the process-global RNGs) is added.
        keep_last: How many checkpoints to keep (older ones are deleted after a save).
    """

    def __init__(self, directory: str | os.PathLike, components: Mapping[str, Any], keep_last: int = 2):
        if isinstance(keep_last, bool) or not isinstance(keep_last, int) or keep_last < 1:
            raise ValueError(f"keep_last must be an int >= 1, got {keep_last!r}")
        if "rng" in components:
            raise ValueError("components must not use the name 'rng' (the process-global RNGs)")
        for name, c in components.items():
            if not (callable(getattr(c, "state_dict", None)) and callable(getattr(c, "load_state_dict", None))):
                raise ValueError(f"component {name!r} ({type(c).__name__}) has no state_dict / load_state_dict")
        self.directory = Path(directory)
        self.keep_last = keep_last
        self._checkpoint = Checkpoint(format="archive", strict="error")
        adapter = StateDictCheckpointAdapter()  # tensors + a JSON schema: loads without unpickling anything
        for name, c in {**components, "rng": GlobalRNGState()}.items():
            self._checkpoint.register(name, c, adapter=adapter)

    def path(self, step: int) -> Path:
        """The file of the checkpoint at ``step``."""
        return _checkpoint_path(self.directory, step)

    def steps(self) -> list[int]:
        """The steps of the checkpoint files present, ascending (whole or not)."""
        return _checkpoint_steps(self.directory)

    def save(self, step: int, metadata: Mapping[str, Any] | None = None) -> Path:
        """Writes the checkpoint of ``step`` atomically, then deletes all but the newest ``keep_last``."""
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise ValueError(f"step must be an int >= 0, got {step!r}")
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self._checkpoint.save(self.path(step), metadata={"step": step, **(metadata or {})})
        for old in self.steps()[: -self.keep_last]:
            self.path(old).unlink(missing_ok=True)
        return path

    def load_latest(self) -> int | None:
        """Restores every component from the newest checkpoint that loads; returns its step (``None``: none did).

        A checkpoint that cannot be read (truncated, corrupt, or of other components) gives a
        ``RuntimeWarning`` naming the file, and the previous one is tried.
        """
        self.remove_partial_writes()
        for step in reversed(self.steps()):
            path = self.path(step)
            try:
                self._checkpoint.load(path)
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
    """An exclusive lock on a run folder (``<folder>/.lock``), held while a process trains there.

    The operating system releases it when the process ends, however it ends
    (SIGKILL included), so a stale lock never blocks a resume. A second process
    gets :class:`RunLockedError` naming the holder's PID.
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self._fd: int | None = None

    def acquire(self) -> "RunLock":
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.folder / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunLockedError(f"run folder {self.folder} is in use by another process (PID {holder}); "
                                 "wait for it to finish or stop it") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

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
# new layout. CONFIG_MOVES maps an old dotted prefix to its new place; CONFIG_ADDED maps an option
# added later to the value that reproduces a run written without it.
CONFIG_MOVES = {
    "env.trpo": "trpo",                             # TRPO's settings became the `trpo` config group
    "env.policy.init_log_std": "trpo.init_log_std",
}
CONFIG_ADDED = {
    "imports": [],
    "trpo.bootstrap_truncated": True,               # the behaviour before the option existed
    "trpo.obs_norm": False,
    "trpo.obs_norm_clip": 10.0,
    "trpo.critic_time": False,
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
    flat = _upgrade_bo_schedule(flatten_config(config))
    moved: dict[str, Any] = {}
    for key, v in flat.items():
        for old, new in CONFIG_MOVES.items():
            if key == old or key.startswith(old + "."):
                key = new + key[len(old):]
                break
        moved[key] = v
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
    checkpoint = Checkpoint(format="archive", strict="error")
    holder = _StateHolder()
    checkpoint.register(name, holder, adapter=StateDictCheckpointAdapter())
    if name not in checkpoint.manifest(path)["components"]:
        raise KeyError(f"checkpoint {path} holds no component {name!r}")
    checkpoint.load(path, components=[name])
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


def load_policy(run_dir: str | os.PathLike, file: str = "final_policy.pt"):
    """The trained policy of a run folder: the actor its ``config.yaml`` describes, with the weights of ``file``.

    ``policy = load_policy("runs/cliff_walker/fpo_ucb_s/seed0")`` gives a ``ProbabilisticActor`` (reading
    ``"observation"``); the weights are read with ``torch.load(..., weights_only=True)``. ``file=policy_file(n)``
    loads the policy a run saved after update ``n`` (``policy_every``).
    """
    import torch
    import yaml

    from torchrl_fpo.envs import make_env
    from torchrl_fpo.models import make_actor, make_obs_norm

    run_dir = Path(run_dir)
    for needed in ("config.yaml", file):
        if not (run_dir / needed).is_file():
            raise FileNotFoundError(f"run_dir {run_dir} has no {needed} (a run folder written by recipes/train.py)")
    config = upgrade_config(yaml.safe_load((run_dir / "config.yaml").read_text()))
    import importlib

    for module in config.get("imports") or []:  # where the run's task was registered
        importlib.import_module(module)
    options = dict(config["env"]["options"])
    for layout in ("num_workers", "num_threads", "num_processes"):  # one row: one process, one thread
        if layout in options:
            options[layout] = 1
    if "row_backend" in options:
        options["row_backend"] = "fork"
    env, _ = make_env(config["env"]["name"], 1, **options)
    try:
        trpo = config["trpo"]
        actor = make_actor(env, **config["env"]["policy"], init_log_std=trpo["init_log_std"],
                           obs_norm=make_obs_norm(env, trpo["obs_norm"], trpo["obs_norm_clip"]))
    finally:
        env.close()
    actor.load_state_dict(torch.load(run_dir / file, weights_only=True))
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
        data = torch.load(path, map_location="cpu", weights_only=True)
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
