"""A run's TorchRL logger (``logger.backend``: csv, tensorboard or wandb), writing under the run folder."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import CSVLogger, get_logger

__all__ = ["LOGGERS", "make_logger", "close_logger"]

LOGGERS = ("csv", "tensorboard", "wandb")


def make_logger(cfg: DictConfig, run_dir: Path):
    """The run's TorchRL logger (``logger.backend``), writing under ``<run_dir>/logs``."""
    lcfg = OmegaConf.to_container(cfg.logger, resolve=True) if cfg.get("logger") is not None else {"backend": "csv"}
    backend = lcfg.pop("backend")
    if backend not in LOGGERS:
        raise ValueError(f"logger.backend must be one of {LOGGERS}, got {backend!r}")
    if backend == "csv":
        return CSVLogger(exp_name="logs", log_dir=str(run_dir))
    if backend == "tensorboard":  # event files in <run_dir>/logs
        return get_logger(backend, logger_name=str(run_dir), experiment_name="logs", **lcfg)
    # wandb: one wandb run per run folder (its files under <run_dir>/logs), named by task, method and seed, with
    # the run's resolved config
    logger = get_logger(
        backend,
        logger_name=str(run_dir / "logs"),
        experiment_name=f"{cfg.env.name}-{cfg.method.name}-seed{cfg.seed}",
        **lcfg,
    )
    logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
    return logger


def close_logger(logger) -> None:
    """Ends a TorchRL logger's run: wandb's ``finish`` (its files written whole), TensorBoard's ``close``."""
    experiment = getattr(logger, "experiment", None) if logger is not None else None
    for method in ("finish", "close"):
        if callable(getattr(experiment, method, None)):
            getattr(experiment, method)()
            return
