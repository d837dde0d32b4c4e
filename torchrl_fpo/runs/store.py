"""A run's checkpoints: rotated, atomic archives of every stateful part, loaded all or nothing, refused unless they
hold tensors and JSON only.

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
and the entry.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import re
import shutil
import warnings
from pathlib import Path
from typing import Any, Mapping

from torchrl.checkpoint import Checkpoint, CheckpointRotation, GlobalRNGState, StateDictCheckpointAdapter

from torchrl_fpo.runs.config import flatten_config, unflatten_config
from torchrl_fpo.runs.migrations import upgrade_config

__all__ = ["PREFIX", "RunCheckpointer", "UnsafeFileError", "CheckpointConfigError", "read_component_state"]

PREFIX = "checkpoint"
_NAME = re.compile(rf"^{PREFIX}-(\d+)\.torchrl$")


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
# the format entries tensordict 0.15 adds to a meta.json, and the only values a plain TensorDict's has: the class is
# what the loader would import and build, so any other one is refused before the loader sees it
_FORMAT_ENTRIES = {"_format_version": 1, "_class": "tensordict:TensorDict"}


def _check_plain_payload(directory: Path, where: str) -> None:
    """Refuses one component's payload (``directory``, as TorchRL's state-dict adapter wrote it) unless it is the
    JSON schema ``state.json`` plus a flat TensorDict of plain tensors (``state/meta.json`` and
    ``state/tensor_<n>.memmap``): any other entry could only be read by unpickling it.

    Raises:
        UnsafeFileError: naming ``where`` (the checkpoint and component) and the entry.
    """

    def refuse(entry: str, why: str):
        raise UnsafeFileError(
            f"{where}: entry {entry!r} {why}; a checkpoint holds tensors and JSON only, so it is "
            "not loaded (nothing in it was executed)"
        )

    for p in sorted(directory.rglob("*")):
        rel = p.relative_to(directory).as_posix()
        if p.is_symlink():
            refuse(rel, "is a symbolic link")
        if p.is_dir():
            if rel != "state":
                refuse(rel, "is a folder of its own")
            continue
        ok = rel in ("state.json", "state/meta.json") or (
            rel.startswith("state/") and rel.endswith(".memmap") and _TENSOR_ENTRY.match(rel[6:-7])
        )
        if not ok:
            refuse(rel, "is not one of the tensor or JSON files")
    try:
        meta = json.loads((directory / "state" / "meta.json").read_text())
    except (OSError, ValueError) as err:
        raise UnsafeFileError(f"{where}: entry 'state/meta.json' is missing or not JSON ({err})") from None
    if not isinstance(meta, dict) or meta.get("_type") != _TENSORDICT_TYPE:
        refuse(
            "state/meta.json",
            f"describes a {meta.get('_type') if isinstance(meta, dict) else meta!r}, not a plain TensorDict",
        )
    for key, value in meta.items():
        if key in ("shape", "device", "_type"):
            continue
        if key in _FORMAT_ENTRIES:  # tensordict >= 0.15 names its layout version and the class it loads as
            if value != _FORMAT_ENTRIES[key]:
                refuse(f"state/meta.json:{key}", f"is {value!r}, not {_FORMAT_ENTRIES[key]!r} (a plain TensorDict)")
            continue
        if (
            not _TENSOR_ENTRY.match(key)
            or not isinstance(value, dict)
            or set(value) - _TENSOR_META_KEYS
            or not (directory / "state" / f"{key}.memmap").is_file()
        ):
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

    def __init__(
        self,
        directory: str | os.PathLike,
        components: Mapping[str, Any],
        keep_last: int = 2,
        config: Mapping[str, Any] | None = None,
    ):
        if isinstance(keep_last, bool) or not isinstance(keep_last, int) or keep_last < 1:
            raise ValueError(f"keep_last must be an int >= 1, got {keep_last!r}")
        if "rng" in components:
            raise ValueError("components must not use the name 'rng' (the process-global RNGs)")
        for name, c in components.items():
            if not (callable(getattr(c, "state_dict", None)) and callable(getattr(c, "load_state_dict", None))):
                raise ValueError(f"component {name!r} ({type(c).__name__}) has no state_dict / load_state_dict")
        if config is not None and not isinstance(config, Mapping):
            raise ValueError(
                f"config must be a mapping of the run's resume-relevant options, got {type(config).__name__}"
            )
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
            raise CheckpointConfigError(
                f"checkpoint {path}: its config hash differs from this run's and it holds no config to compare"
            )
        upgraded = flatten_config(upgrade_config(unflatten_config(saved)))
        # options a layout change added (absent from the saved config) count only where this run has them
        keys = set(self._config) | (set(upgraded) & set(saved))
        saved = upgraded
        diffs = sorted(k for k in keys if saved.get(k, "<absent>") != self._config.get(k, "<absent>"))
        if diffs:
            show = ", ".join(
                f"{k}: {saved.get(k, '<absent>')!r} (checkpoint) vs {self._config.get(k, '<absent>')!r} (this run)"
                for k in diffs[:10]
            )
            raise CheckpointConfigError(
                f"checkpoint {path} was written by a run with another config ({show}); it "
                "does not belong to this run folder: remove it, or resume with that config"
            )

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
                warnings.warn(
                    f"checkpoint {path} could not be loaded ({type(err).__name__}: {err}); trying the previous one",
                    RuntimeWarning,
                    stacklevel=2,
                )
                continue
            return step
        return None

    def remove_partial_writes(self) -> None:
        """Deletes the temporary files of writes that a kill interrupted."""
        if self.directory.is_dir():
            for p in self.directory.iterdir():
                if p.name.startswith(f".{PREFIX}-"):
                    shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)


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
