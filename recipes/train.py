"""Train a policy with FPO or a baseline, read top to bottom.

    python recipes/train.py env=cliff_walker method=naive seed=0
    python recipes/train.py env=cliff_walker method=random iterations=50 batch_size=5000
    python recipes/train.py -m env=cliff_walker method=naive,random seed='range(5)'

Each run writes into its folder ``metrics.csv`` (one row per iteration),
``summary.json`` (final J of the stochastic policy and of its mean action; for
discrete θ also the final return, episode length and velocity per θ value,
``final_R_theta_<θ>`` etc.; the resolved config) and TorchRL's CSV logs under ``logs/``.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import hydra
import torch
import yaml
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import StepCounter
from torchrl.record.loggers import CSVLogger, get_logger

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

from torchrl_fpo.checkpoint import (  # noqa: E402
    BO_DATA_FILE, POLICIES_DIR, RunCheckpointer, RunLock, config_differences, flatten_config, load_policy,
    policy_file, provenance, read_json_lines, save_bo_data, save_policy, upgrade_config,
)
from torchrl_fpo.envs import make_base_env, make_env  # noqa: E402
from torchrl_fpo.envs.registry import import_task_modules  # noqa: E402
from torchrl_fpo.evaluation import ExpectedReturn  # noqa: E402
from torchrl_fpo.models import count_parameters, make_models  # noqa: E402
from torchrl_fpo.protocols import check_policy_optimizer, missing_optimizer_methods  # noqa: E402
from torchrl_fpo.trainer import FPOTrainer  # noqa: E402


def _csv_value(key: str, value):
    """A metric as written to metrics.csv: floats to 7 significant digits (what float32 training numbers carry),
    wall-clock seconds (``*_s``) to 4; ints and text as they are."""
    if isinstance(value, float) and not isinstance(value, bool):
        return format(value, ".4g" if key.endswith("_s") else ".7g")
    return value


def write_metrics(path: Path, rows: list[dict]) -> None:
    """Rewrites metrics.csv with every column any row has (rows are few; the file stays whole)."""
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, restval="")
        w.writeheader()
        w.writerows({k: _csv_value(k, v) for k, v in row.items()} for row in rows)
    os.replace(tmp, path)


class MetricsFile:
    """metrics.csv during a run: appended to while the rows keep its columns, rewritten whole
    (:func:`write_metrics`) when a row brings a new one, or when the rows are not those already written plus
    new ones. A whole rewrite per iteration grew with the run (70 ms at 1000 rows); the file is the same."""

    def __init__(self, path: Path):
        self.path = path
        self._columns: list[str] | None = None
        self._written: list[dict] = []

    def write(self, rows: list[dict]) -> None:
        k = len(self._written)
        new = rows[k:]
        if (self._columns is None or len(rows) < k or any(a is not b for a, b in zip(rows, self._written))
                or any(key not in self._columns for row in new for key in row)):
            write_metrics(self.path, rows)
            self._columns = []
            for row in rows:
                self._columns += [c for c in row if c not in self._columns]
        elif new:
            with open(self.path, "a", newline="") as f:
                csv.DictWriter(f, fieldnames=self._columns, restval="").writerows(
                    {c: _csv_value(c, v) for c, v in row.items()} for row in new)
        self._written = list(rows)


# Keys that may differ between a run's saved config and the command resuming it: they change neither
# the numbers nor the budget already spent (iterations may be raised to extend a run).
RESUME_NEUTRAL_KEYS = {"progress", "threads", "output_dir", "resume", "checkpoint_every", "policy_every", "iterations",
                       "env.iterations", "env.options.num_threads", "env.options.num_processes",
                       "env.options.row_backend", "logger.backend", "logger.wandb_kwargs.project",
                       "logger.wandb_kwargs.mode",
                       # per-task defaults read only through method.schedule.psi_search and the UCB surrogate's
                       # refit_every, which are compared themselves (a baseline's run does not depend on them)
                       "env.ucb_refit_every", "env.bo_psi_search"}
LOGGERS = ("csv", "tensorboard", "wandb")
# ALOQ trains without a policy optimiser; the default one (TRPO's, unused) is the only one it accepts
ALOQ_IGNORED_OPTIMIZER = "torchrl_fpo.objectives.TRPOLoss"
RUN_FILES = ("config.yaml", "metrics.csv", "summary.json", "final_policy.pt", BO_DATA_FILE, "checkpoints", "logs",
             "resume_log.jsonl", POLICIES_DIR)


def make_optimizer(options: dict, actor, critic):
    """The policy optimiser of the ``optimizer`` config group: ``_target_`` (e.g. ``torchrl_fpo.objectives.TRPOLoss``)
    built on the actor and critic with the group's other options; errors name the option (``optimizer.<key>``)."""
    options = dict(options)
    target = options.pop("_target_", None)
    if not isinstance(target, str) or not target:
        raise ValueError(f"optimizer._target_ must name a policy optimiser class (e.g. torchrl_fpo.objectives.TRPOLoss), "
                         f"got {target!r}")
    try:
        cls = get_class(target)
    except Exception as err:
        raise ValueError(f"optimizer._target_: cannot import {target!r} ({err})") from None
    missing = missing_optimizer_methods(cls) if isinstance(cls, type) else ["(not a class)"]
    if missing:
        raise ValueError(f"optimizer._target_: {target} must be a policy optimiser (torchrl_fpo.protocols."
                         f"PolicyOptimizer: TRPOLoss, PPOLoss or your own); it lacks {', '.join(missing)}")
    try:
        loss = cls(actor, critic, **options)
    except (TypeError, ValueError) as err:  # name the recipe's option: optimizer.<key>
        key = next((k for k in options if str(err).startswith(k + " ")), None)
        raise ValueError(f"optimizer.{err}" if key else f"optimizer ({target}): {err}") from None
    check_policy_optimizer(loss, "optimizer")
    return loss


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
    logger = get_logger(backend, logger_name=str(run_dir / "logs"),
                        experiment_name=f"{cfg.env.name}-{cfg.method.name}-seed{cfg.seed}", **lcfg)
    logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
    return logger


def close_logger(logger) -> None:
    """Ends a TorchRL logger's run: wandb's ``finish`` (its files written whole), TensorBoard's ``close``."""
    experiment = getattr(logger, "experiment", None) if logger is not None else None
    for method in ("finish", "close"):
        if callable(getattr(experiment, method, None)):
            getattr(experiment, method)()
            return


def _check_run_options(cfg: DictConfig) -> None:
    if cfg.resume not in ("auto", "never"):
        raise ValueError(f"resume must be 'auto' (continue from the folder's latest checkpoint) or 'never' "
                         f"(move the old folder aside and start over), got {cfg.resume!r}")
    k = cfg.checkpoint_every
    if isinstance(k, bool) or not isinstance(k, int) or k < 0:
        raise ValueError(f"checkpoint_every must be an int >= 0 (iterations between checkpoints; 0: none), got {k!r}")
    k = cfg.get("policy_every", 0)
    if isinstance(k, bool) or not isinstance(k, int) or k < 0:
        raise ValueError(f"policy_every must be an int >= 0 (iterations between saved policies; 0: none), got {k!r}")
    for key, low in (("iterations", 0), ("seed", 0), ("num_envs", 1), ("batch_size", 1), ("eval_every", 1)):
        v = cfg[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ValueError(f"{key} must be an int >= {low}, got {v!r}")
    v = cfg.get("threads")
    if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
        raise ValueError(f"threads must be null (torch's default) or an int >= 1, got {v!r}")
    if not isinstance(cfg.get("progress"), bool):
        raise ValueError(f"progress must be true or false, got {cfg.get('progress')!r}")


def _move_aside(run_dir: Path, lock: RunLock) -> RunLock:
    """resume=never: an existing run folder is renamed ``<name>.old-<time>`` and a fresh one started."""
    if not any((run_dir / f).exists() for f in RUN_FILES):
        return lock
    aside = run_dir.with_name(f"{run_dir.name}.old-{time.strftime('%Y%m%d-%H%M%S')}")
    run_dir.rename(aside)
    new = RunLock(run_dir).acquire()
    lock.release()
    if (aside / ".hydra").is_dir():  # this command's own Hydra record belongs to the new run
        shutil.move(str(aside / ".hydra"), str(run_dir / ".hydra"))
    print(f"resume=never: moved the previous run to {aside}")
    return new


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


@dataclass
class Built:
    """What :func:`build` makes: the trainer (holding env, loss, schedule, evaluator), the actor, θ's
    variable, the J-estimation env factory ``eval_env(batch, seed_offset)`` and the horizon."""

    trainer: FPOTrainer
    actor: object
    variable: object
    eval_env: object
    horizon: int


def build(cfg: DictConfig, on_iteration=None) -> Built:
    """Every part of a run, from ``cfg``, in a fixed order (the global seed first)."""
    imports = cfg.get("imports")
    import_task_modules(OmegaConf.to_container(imports) if OmegaConf.is_config(imports) else imports)
    seed = int(cfg.seed)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(seed)
    env_opts = OmegaConf.to_container(cfg.env.options, resolve=True)
    if env_opts.get("row_backend") == "ray":  # row blocks on Ray actors: join the cluster (RAY_ADDRESS) or start one
        import ray

        if not ray.is_initialized():
            ray.init(address=os.environ.get("RAY_ADDRESS"), log_to_driver=False)

    # 1. The training env: `num_envs` rows, θ ~ q_ψ drawn by SampleEnvVariable at every reset.
    env, variable = make_env(cfg.env.name, int(cfg.num_envs), seed=seed, **env_opts)

    # 2. Policy (never sees θ) and critic (sees θ; with model.critic_time also the time left, from a
    #    StepCounter), sharing the observation normaliser if model.obs_norm; and the policy optimiser.
    model = OmegaConf.to_container(cfg.model, resolve=True)
    horizon = int(cfg.env.horizon)
    if model.get("critic_time") is True and "step_count" not in env.observation_spec.keys():
        env.append_transform(StepCounter())  # the built-in tasks count steps themselves
    actor, critic = make_models(env, model, OmegaConf.to_container(cfg.env.policy, resolve=True),
                                OmegaConf.to_container(cfg.env.critic, resolve=True), horizon)
    optimizer = OmegaConf.to_container(cfg.optimizer, resolve=True)
    if cfg.method.get("loop") == "aloq" and optimizer.get("_target_") != ALOQ_IGNORED_OPTIMIZER:
        raise ValueError(f"method={cfg.method.name} (ALOQ) has no policy optimiser: it searches the policy's "
                         f"parameters by Bayesian optimisation itself, so optimizer._target_="
                         f"{optimizer.get('_target_')!r} does not apply (leave optimizer at trpo or trpo_rllab)")
    loss = make_optimizer(optimizer, actor, critic)

    # 3. J estimation with fresh rollouts under p(θ), on its own envs and seeds (env.eval_options override).
    overrides = cfg.env.get("eval_options")
    eval_opts = {**env_opts, **(OmegaConf.to_container(overrides, resolve=True) if overrides else {})}

    def eval_env(batch: int, seed_offset: int):
        return make_base_env(cfg.env.name, batch, seed=seed + seed_offset, **eval_opts)[0]

    evaluator = ExpectedReturn(lambda b: eval_env(b, 10_000), variable, max_steps=horizon,
                               seed=seed + 20_000, **cfg.eval)

    # 4. The method: a ψ schedule, and optionally a batch processor (Enum, EPOpt, OFFER); or ALOQ's own loop.
    if cfg.method.get("loop") == "aloq":
        from torchrl_fpo.baselines import ALOQ, ALOQTrainer

        a = cfg.method.aloq
        dim = count_parameters(actor)
        aloq = ALOQ(variable, dim, bound=float(a.bound), init_points=int(a.init_points),
                    quadrature_nodes=int(a.quadrature_nodes), theta_grid=int(a.theta_grid),
                    num_restarts=int(a.num_restarts), raw_samples=int(a.raw_samples), seed=seed)
        rollouts = ExpectedReturn(lambda b: eval_env(b, 50_000), variable, max_steps=horizon, rollouts_per_node=1,
                                  seed=seed + 60_000)
        trainer = ALOQTrainer(actor=actor, variable=variable, rollouts=rollouts, evaluator=evaluator,
                              iterations=int(cfg.iterations), eval_every=int(cfg.eval_every), aloq=aloq, seed=seed,
                              progress=bool(cfg.progress), on_iteration=on_iteration,
                              label=f"{cfg.env.name}/{cfg.method.name}/seed{seed}")
        env.close()
        return Built(trainer, actor, variable, eval_env, horizon)
    elif cfg.method.get("loop") is not None:
        raise ValueError(f"method.loop must be 'aloq' or absent (the FPO loop), got {cfg.method.loop!r}")
    schedule = instantiate(cfg.method.schedule)(variable)
    processor = instantiate(cfg.method.processor) if cfg.method.get("processor") else None

    trainer = FPOTrainer(env=env, actor=actor, loss=loss, schedule=schedule, evaluator=evaluator,
                         iterations=int(cfg.iterations), batch_size=int(cfg.batch_size), horizon=horizon,
                         processor=processor, logger=None, on_iteration=on_iteration,
                         progress=bool(cfg.progress), seed=seed, eval_every=int(cfg.eval_every),
                         label=f"{cfg.env.name}/{cfg.method.name}/seed{seed}")
    return Built(trainer, actor, variable, eval_env, horizon)


def run(cfg: DictConfig, run_dir: str | os.PathLike) -> dict:
    """Builds everything from ``cfg``, trains (resuming from the folder's checkpoint), evaluates, and
    writes the run folder. Returns the summary."""
    start = time.perf_counter()
    run_dir = Path(run_dir)
    _check_run_options(cfg)
    lock = RunLock(run_dir).acquire()  # one process per run folder
    trainer = None
    try:
        if cfg.resume == "never":
            lock = _move_aside(run_dir, lock)
        config = OmegaConf.to_container(cfg, resolve=True)
        saved = yaml.safe_load((run_dir / "config.yaml").read_text()) if (run_dir / "config.yaml").exists() else None
        if saved is not None:
            saved = upgrade_config(saved)  # a run written before a config change reads as today's layout
            diffs = config_differences(saved, config, RESUME_NEUTRAL_KEYS)
            if diffs:
                show = ", ".join(f"{k}: {flatten_config(saved).get(k, '<absent>')!r} -> "
                                 f"{flatten_config(config).get(k, '<absent>')!r}" for k in diffs[:10])
                raise ValueError(f"output_dir {run_dir} holds a run with another config ({show}); resume it with "
                                 "the same settings, or pass resume=never to move it aside and start over")

        rows: list[dict] = []
        every = int(cfg.checkpoint_every)
        policy_every = int(cfg.get("policy_every", 0))
        iterations = int(cfg.iterations)

        metrics = MetricsFile(run_dir / "metrics.csv")

        def on_iteration(row):
            rows.append(row)
            metrics.write(rows)
            n = row["iteration"]
            if policy_every and n % policy_every == 0:
                save_policy(actor, run_dir / policy_file(n))  # `actor` is bound below, before training starts
            if every and (n % every == 0 or n == iterations):
                checkpointer.save(n)

        built = build(cfg, on_iteration)
        trainer, actor, variable, schedule = built.trainer, built.actor, built.variable, built.trainer.schedule
        eval_env, horizon, seed = built.eval_env, built.horizon, int(cfg.seed)

        # 5. Resume from the folder's latest checkpoint, if any (the config matched above).
        # Each checkpoint carries the resume-relevant config: one copied in from another run is refused by name.
        checkpointer = RunCheckpointer(run_dir / "checkpoints", trainer.checkpoint_components(),
                                       config={k: v for k, v in flatten_config(config).items()
                                               if k not in RESUME_NEUTRAL_KEYS})
        resumed = checkpointer.load_latest() if saved is not None else None
        if saved is not None:
            if resumed is not None and resumed != iterations and schedule.depends_on_num_iterations and \
                    int(saved["iterations"]) != iterations:
                warnings.warn(f"iterations changed from {saved['iterations']} to {iterations}: "
                              f"{type(schedule).__name__} reads n/N, so this run differs from one started with "
                              f"{iterations} iterations", RuntimeWarning, stacklevel=2)
        if resumed is None:  # a fresh start: nothing of an earlier, uncheckpointed attempt is kept
            for name in ("metrics.csv", "summary.json", "final_policy.pt", BO_DATA_FILE, "logs", POLICIES_DIR):
                p = run_dir / name
                shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
        else:
            shutil.rmtree(run_dir / "logs", ignore_errors=True)  # rebuilt from the restored rows below
        _write_atomic(run_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
        trainer.logger = make_logger(cfg, run_dir)
        for row in trainer.history:  # TorchRL's CSV logs: exactly the restored rows, no duplicates
            trainer.log_row(row)
        rows.extend(trainer.history)
        metrics.write(rows)
        summary_path = run_dir / "summary.json"
        if resumed == iterations and summary_path.exists():
            summary = json.loads(summary_path.read_text())
            if summary.get("iterations") == iterations:
                print(f"[{cfg.env.name} / {cfg.method.name} / seed {seed}] already finished: final J = "
                      f"{summary['final_J']:.1f} -> {run_dir}")
                return summary
        if saved is not None:  # a resumed (or, with no checkpoint to load, restarted) run
            with open(run_dir / "resume_log.jsonl", "a") as f:
                f.write(json.dumps({"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "from_iteration": resumed or 0,
                                    "iterations": iterations, "git_commit": provenance(ROOT)["git_commit"]}) + "\n")

        # 6. Train; metrics.csv is rewritten after every iteration, a checkpoint every `checkpoint_every`.
        trainer.train()
        trainer.shutdown()
        train_wall = trainer.history[-1]["wall_s"] if trainer.history else 0.0

        # 7. Final evaluation of the saved weights: the policy as trained (stochastic) and its mean action.
        save_policy(actor, run_dir / "final_policy.pt")
        save_bo_data(run_dir, schedule.state_dict())  # a BO run's GP data, kept when its checkpoints are not
        policy = load_policy(run_dir)
        m_final = cfg.final_eval.rollouts_per_node
        if m_final is None:
            m_final = 50 if variable.is_discrete else 20
        final = {}
        for name, deterministic, offset in (("final_J", False, 30_000), ("final_J_mean_action", True, 40_000)):
            if cfg.progress:
                print(f"[{cfg.env.name} / {cfg.method.name} / seed {seed}] final evaluation: J of the "
                      f"{'mean action' if deterministic else 'trained policy'} ({int(m_final)} rollouts per θ node)",
                      flush=True)
            ev = ExpectedReturn(lambda b, o=offset: eval_env(b, o), variable, max_steps=horizon,
                                rollouts_per_node=int(m_final), max_nodes=int(cfg.final_eval.max_nodes),
                                seed=seed + offset, deterministic=deterministic)
            try:
                res = ev(policy)
            finally:
                ev.close()
            final[name] = res.value
            final[f"{name}_error"] = res.error
            final[f"{name}_steps"] = res.num_steps
            if not deterministic:
                final["per_node"] = res.per_node("final_")  # discrete θ: the return, length, velocity per θ_l

        summary = {
            "env": cfg.env.name,
            "method": cfg.method.name,
            "seed": seed,
            "iterations": iterations,
            "env_steps": rows[-1]["env_steps"] if rows else 0,
            "eval_steps": rows[-1]["eval_steps"] if rows else 0,
            "final_J": final["final_J"],
            "final_J_error": final["final_J_error"],
            "final_J_mean_action": final["final_J_mean_action"],
            "final_J_mean_action_error": final["final_J_mean_action_error"],
            "final_eval_steps": final["final_J_steps"] + final["final_J_mean_action_steps"],
            **final["per_node"],
            "policy_parameters": count_parameters(actor),
            "train_wall_s": train_wall,
            "wall_s": time.perf_counter() - start,
            "provenance": {**provenance(ROOT), "resumes": len(read_json_lines(run_dir / "resume_log.jsonl"))},
            "config": OmegaConf.to_container(cfg, resolve=True),
        }
        _write_atomic(summary_path, json.dumps(summary, indent=2))
        print(f"[{cfg.env.name} / {cfg.method.name} / seed {seed}] final J = {summary['final_J']:.1f} "
              f"± {summary['final_J_error']:.1f} (mean action {summary['final_J_mean_action']:.1f}), "
              f"{summary['env_steps']} env steps, {summary['wall_s']:.0f} s -> {run_dir}")
        return summary
    finally:
        if trainer is not None:
            trainer.shutdown()
            close_logger(trainer.logger)
        lock.release()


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
