"""Where a result comes from: the commit, the package versions and the CPU a run or benchmark used."""

from __future__ import annotations

import functools
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

__all__ = ["provenance", "cpu_kind"]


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
    for name in (
        "torch",
        "torchrl",
        "tensordict",
        "botorch",
        "gpytorch",
        "mujoco",
        "gymnasium",
        "hydra-core",
        "numpy",
        *extra_packages,
    ):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    root = Path(root) if root is not None else Path(__file__).resolve().parents[1]
    commit = _git(root, "rev-parse", "HEAD")
    status = (
        _git(
            root,
            "status",
            "--porcelain",
            "--untracked-files=no",
            "--",
            ".",
            ":(exclude)benchmarks/results",
            ":(exclude)experiments",
        )
        if commit
        else None
    )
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
