"""A Hydra launcher that runs multirun jobs as Ray tasks (``hydra/launcher=torchrl_fpo_ray``; the recipes'
``launcher=ray``), on a local Ray instance or a cluster (``address``). Written on Ray directly: Hydra's own
Ray launcher pins ``cloudpickle<3`` and brings boto3 and Ray's dashboard stack.

Each job is one Ray task holding ``num_cpus`` CPUs; jobs start as the cluster has room, and the launcher
returns when every job has ended. The job itself is the recipe's, so the run folder's lock, resume from the
latest checkpoint and config refusal hold as under every launcher.
"""

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

from hydra.core.config_store import ConfigStore
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, configure_log, filter_overrides, run_job, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, open_dict

log = logging.getLogger(__name__)


@dataclass
class RayLauncherConf:
    _target_: str = "hydra_plugins.torchrl_fpo_ray_launcher.RayLauncher"
    address: Optional[str] = None  # None: a Ray instance on this host (started if none runs); "auto": the cluster
    num_cpus: float = 1.0  # CPUs each job holds
    init_kwargs: Optional[dict] = None  # more keyword arguments of ray.init


ConfigStore.instance().store(
    group="hydra/launcher", name="torchrl_fpo_ray", node=RayLauncherConf, provider="torchrl_fpo"
)


def _execute(
    hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig, singleton_state: dict
) -> JobReturn:
    """One job in a Ray worker: Hydra's global state as the driver had it, then the job."""
    setup_globals()
    Singleton.set_state(singleton_state)
    return run_job(
        hydra_context=hydra_context,
        task_function=task_function,
        config=config,
        job_dir_key="hydra.sweep.dir",
        job_subdir_key="hydra.sweep.subdir",
    )


class RayLauncher(Launcher):
    def __init__(self, address: Optional[str] = None, num_cpus: float = 1.0, init_kwargs: Optional[dict] = None):
        if not num_cpus > 0:
            raise ValueError(f"hydra.launcher.num_cpus must be > 0, got {num_cpus!r}")
        self.address = address or None  # "" (an empty RAY_ADDRESS): this host
        self.num_cpus, self.init_kwargs = float(num_cpus), dict(init_kwargs or {})
        self.config: Optional[DictConfig] = None
        self.task_function: Optional[TaskFunction] = None
        self.hydra_context: Optional[HydraContext] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        import ray

        setup_globals()
        assert self.config is not None and self.hydra_context is not None and self.task_function is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        started = not ray.is_initialized()
        if started:
            ray.init(address=self.address, **self.init_kwargs)
        log.info(
            f"Ray launcher: {len(job_overrides)} jobs, {self.num_cpus:g} CPUs each, "
            f"sweep output dir: {self.config.hydra.sweep.dir}"
        )
        remote = ray.remote(num_cpus=self.num_cpus, max_retries=0)(_execute)
        state = Singleton.get_state()
        refs = []
        for i, overrides in enumerate(job_overrides):
            idx = initial_job_idx + i
            log.info(f"\t#{idx} : {' '.join(filter_overrides(overrides))}")
            sweep_config = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            with open_dict(sweep_config):
                sweep_config.hydra.job.id = f"ray_{idx}"
                sweep_config.hydra.job.num = idx
            refs.append(remote.remote(self.hydra_context, self.task_function, sweep_config, state))
        try:
            return ray.get(refs)
        finally:
            if started:
                ray.shutdown()
