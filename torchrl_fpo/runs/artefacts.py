"""What a run leaves besides its checkpoints: the saved policies, the GP data of a BO schedule, JSON-lines logs;
read back as data (``torch.load(..., weights_only=True)``), never by importing a module named in the folder."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any, Mapping

from torchrl_fpo.runs.migrations import upgrade_config
from torchrl_fpo.runs.store import UnsafeFileError, read_component_state

__all__ = [
    "POLICIES_DIR",
    "policy_file",
    "policy_iterations",
    "save_policy",
    "load_policy",
    "BO_DATA_FILE",
    "save_bo_data",
    "load_bo_data",
    "read_json_lines",
]

POLICIES_DIR = "policies"  # a run's saved policies over training (train.py's policy_every)
_POLICY_NAME = re.compile(r"^iteration_(\d+)\.pt$")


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
        raise UnsafeFileError(
            f"{path}: not {what} (tensors only, read with weights_only=True): "
            f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
        ) from None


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
    data = {
        "X": schedule_state["X"].detach().to(torch.float64).cpu(),
        "Y": schedule_state["Y"].detach().to(torch.float64).cpu(),
        "layout": torch.tensor(layout, dtype=torch.int64),
    }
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
            raise ValueError(
                f"{path}: expected a dict with keys X, Y, layout, got "
                f"{sorted(data) if isinstance(data, dict) else type(data).__name__}"
            )
        X, Y, layout = data["X"], data["Y"], data["layout"]
        if (
            not all(isinstance(t, torch.Tensor) for t in (X, Y, layout))
            or X.dim() != 2
            or Y.dim() != 1
            or X.shape[0] != Y.shape[0]
            or layout.shape != (2,)
        ):
            raise ValueError(
                f"{path}: expected X of shape (n, d), Y of shape (n,) and a layout of 2 integers, got "
                f"{[tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__ for t in (X, Y, layout)]}"
            )
        from torchrl_fpo.bo.model import FPOInputs

        layout = [int(v) for v in layout]
        need = FPOInputs(*layout).dim
        if need != X.shape[1]:
            raise ValueError(
                f"{path}: X has {X.shape[1]} columns, the layout {layout} needs "
                f"psi_dim + 1 + 2 * fingerprint_dim = {need}"
            )
        return {"X": X.to(torch.float64), "Y": Y.to(torch.float64), "layout": layout}
    try:
        _, state = read_component_state(run_dir, "schedule")
    except (FileNotFoundError, KeyError):
        return None
    if not isinstance(state, dict) or "X" not in state or state.get("layout") is None:
        return None
    return {
        "X": state["X"].to(torch.float64),
        "Y": state["Y"].to(torch.float64),
        "layout": [int(v) for v in state["layout"]],
    }
