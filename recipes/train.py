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
from omegaconf import DictConfig, OmegaConf

from torchrl_fpo.runs.build import Built, build, make_optimizer
from torchrl_fpo.runs.lifecycle import RESUME_NEUTRAL_KEYS, run
from torchrl_fpo.runs.loggers import close_logger, make_logger

# what other scripts (sweep.py, the benchmarks) use from the recipe: the library's run lifecycle and builder
__all__ = ["main", "run", "build", "Built", "make_optimizer", "make_logger", "close_logger", "RESUME_NEUTRAL_KEYS",
           "refuse_renamed_groups"]


# hydra.run.dir is output_dir when one is given, so that Hydra writes nothing outside it
OmegaConf.register_new_resolver("first_given", lambda *values: next((v for v in values if v is not None), None),
                                replace=True)
# a multirun job's leaf folder: its other overrides, or "default" (so no run folder holds another)
OmegaConf.register_new_resolver("or_default", lambda value: value if value else "default", replace=True)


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
        raise ValueError(f"output_dir={cfg.output_dir} in a multirun would send every job to one folder: give "
                         "hydra.sweep.dir instead (each job then writes runs/<method>/seed<k>/... under it)")
    run_dir = cfg.output_dir or hydra_cfg.runtime.output_dir
    run(cfg, run_dir)


def refuse_renamed_groups(argv: list[str]) -> None:
    """Exits naming the replacement of a ``trpo`` override (the group split into ``optimizer`` and ``model``)."""
    for arg in argv:
        key = arg.lstrip("+~").split("=", 1)[0]
        if key == "trpo" or key.startswith("trpo."):
            sys.exit(f"{arg}: the trpo config group is now two: optimizer (trpo, trpo_rllab or ppo; its options as "
                     "optimizer.<key>, e.g. optimizer.max_kl) and model (default or rllab; init_log_std, obs_norm, "
                     "obs_norm_clip, critic_time as model.<key>). trpo=default is optimizer=trpo model=default, "
                     "trpo=rllab is optimizer=trpo_rllab model=rllab")


if __name__ == "__main__":
    refuse_renamed_groups(sys.argv[1:])
    main()
