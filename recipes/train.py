"""Train a policy with FPO or a baseline, read top to bottom.

    python recipes/train.py env=cliff_walker method=naive seed=0
    python recipes/train.py env=cliff_walker method=random iterations=50 batch_size=5000
    python recipes/train.py -m env=cliff_walker method=naive,random seed='range(5)'

Each run writes into its folder ``metrics.csv`` (one row per iteration),
``summary.json`` (final J of the stochastic policy and of its mean action; for
discrete θ also the final return, episode length and velocity per θ value,
``final_R_theta_<θ>`` etc.; the resolved config) and TorchRL's CSV logs under ``logs/``.
The recipe composes the config (``config/train.yaml`` and its groups) and hands it to the library:
:func:`torchrl_fpo.runs.build.build` makes every part, :func:`torchrl_fpo.runs.lifecycle.run` runs the folder.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from torchrl_fpo.runs.config import register_resolvers, renamed_group_error
from torchrl_fpo.runs.lifecycle import run

register_resolvers()  # the config's first_given and or_default


def _die_with_parent() -> None:
    """Launched by a sweep (``TORCHRL_FPO_PARENT_PID``): end when the sweep's process ends (Linux)."""
    parent = os.environ.get("TORCHRL_FPO_PARENT_PID")
    if not parent or not sys.platform.startswith("linux"):
        return
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != int(parent):  # the sweep died before the signal was armed
        sys.exit(f"the sweep (PID {parent}) that launched this run has ended")


def _discard_refused_sweep(sweep: Path) -> None:
    """Removes the folder Hydra made for a multirun this recipe refuses (only Hydra's own records in it), and an
    emptied ``multirun/`` above it: a refused command leaves nothing behind."""
    hydra_files = {"multirun.yaml", "train.log", "overrides.yaml", "hydra.yaml", "config.yaml"}
    if sweep.is_dir() and all(p.is_dir() or p.name in hydra_files for p in sweep.rglob("*")):
        shutil.rmtree(sweep, ignore_errors=True)
        parent = sweep.parent
        if parent.name == "multirun" and parent.is_dir() and not any(parent.iterdir()):
            parent.rmdir()


@hydra.main(config_path="config", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    _die_with_parent()
    hydra_cfg = HydraConfig.get()
    if cfg.output_dir and hydra_cfg.mode == RunMode.MULTIRUN:
        _discard_refused_sweep(Path(hydra_cfg.sweep.dir))
        raise ValueError(
            f"output_dir={cfg.output_dir} in a multirun would send every job to one folder: give "
            "hydra.sweep.dir instead (each job then writes runs/<method>/seed<k>/... under it)"
        )
    run_dir = cfg.output_dir or hydra_cfg.runtime.output_dir
    run(cfg, run_dir)


if __name__ == "__main__":
    if (error := renamed_group_error(sys.argv[1:])) is not None:
        sys.exit(error)
    main()
