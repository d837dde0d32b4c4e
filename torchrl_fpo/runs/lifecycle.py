"""A run's life in its folder: lock it, check a saved config against the command's (resume or refuse), build,
restore the newest checkpoint, train with metrics and checkpoints after every iteration, save the policy and
the GP data, estimate the final J, write ``summary.json``. :func:`run` is what ``recipes/train.py`` calls."""

from __future__ import annotations

import json
import os
import shutil
import time
import warnings
from pathlib import Path
from typing import Callable

import yaml
from omegaconf import DictConfig, OmegaConf

from torchrl_fpo.evaluation import ExpectedReturn
from torchrl_fpo.models import count_parameters
from torchrl_fpo.runs.artefacts import (
    BO_DATA_FILE,
    POLICIES_DIR,
    load_policy,
    policy_file,
    read_json_lines,
    save_bo_data,
    save_policy,
)
from torchrl_fpo.runs.build import Built, build
from torchrl_fpo.runs.config import config_differences, flatten_config
from torchrl_fpo.runs.lock import RunLock
from torchrl_fpo.runs.loggers import close_logger, make_logger
from torchrl_fpo.runs.metrics import MetricsFile
from torchrl_fpo.runs.migrations import upgrade_config
from torchrl_fpo.runs.provenance import provenance
from torchrl_fpo.runs.store import RunCheckpointer

__all__ = ["run", "RESUME_NEUTRAL_KEYS", "RUN_FILES"]

# Keys that may differ between a run's saved config and the command resuming it: they change neither
# the numbers nor the budget already spent (iterations may be raised to extend a run).
RESUME_NEUTRAL_KEYS = {
    "progress",
    "threads",
    "output_dir",
    "resume",
    "checkpoint_every",
    "policy_every",
    "iterations",
    "env.iterations",
    "env.options.num_threads",
    "env.options.num_processes",
    "env.options.row_backend",
    "logger.backend",
    "logger.wandb_kwargs.project",
    "logger.wandb_kwargs.mode",
    # the task's settings of the methods, read only through the method's own options (its
    # psi_search, its surrogate's refit_every and fit_max_points, EPOpt's epsilon and tail), which
    # are compared themselves: a run of another method does not depend on them
    "tuning.ucb_refit_every",
    "tuning.bo_psi_search",
    "tuning.ucb_fit_max_points",
    "tuning.epopt_epsilon",
    "tuning.epopt_tail",
}
RUN_FILES = (
    "config.yaml",
    "metrics.csv",
    "summary.json",
    "final_policy.pt",
    BO_DATA_FILE,
    "checkpoints",
    "logs",
    "resume_log.jsonl",
    POLICIES_DIR,
)


def _check_run_options(cfg: DictConfig) -> None:
    if cfg.resume not in ("auto", "never"):
        raise ValueError(
            f"resume must be 'auto' (continue from the folder's latest checkpoint) or 'never' "
            f"(move the old folder aside and start over), got {cfg.resume!r}"
        )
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


def run(cfg: DictConfig, run_dir: str | os.PathLike, build: Callable[..., Built] = build) -> dict:
    """Builds everything from ``cfg`` (with ``build``: :func:`torchrl_fpo.runs.build.build` or a recipe's own),
    trains (resuming from the folder's checkpoint), evaluates, and writes the run folder. Returns the summary."""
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
                show = ", ".join(
                    f"{k}: {flatten_config(saved).get(k, '<absent>')!r} -> "
                    f"{flatten_config(config).get(k, '<absent>')!r}"
                    for k in diffs[:10]
                )
                raise ValueError(
                    f"output_dir {run_dir} holds a run with another config ({show}); resume it with "
                    "the same settings, or pass resume=never to move it aside and start over"
                )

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
        checkpointer = RunCheckpointer(
            run_dir / "checkpoints",
            trainer.checkpoint_components(),
            config={k: v for k, v in flatten_config(config).items() if k not in RESUME_NEUTRAL_KEYS},
        )
        resumed = checkpointer.load_latest() if saved is not None else None
        if saved is not None:
            if (
                resumed is not None
                and resumed != iterations
                and schedule.depends_on_num_iterations
                and int(saved["iterations"]) != iterations
            ):
                warnings.warn(
                    f"iterations changed from {saved['iterations']} to {iterations}: "
                    f"{type(schedule).__name__} reads n/N, so this run differs from one started with "
                    f"{iterations} iterations",
                    RuntimeWarning,
                    stacklevel=2,
                )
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
                print(
                    f"[{cfg.env.name} / {cfg.method.name} / seed {seed}] already finished: final J = "
                    f"{summary['final_J']:.1f} -> {run_dir}"
                )
                return summary
        if saved is not None:  # a resumed (or, with no checkpoint to load, restarted) run
            with open(run_dir / "resume_log.jsonl", "a") as f:
                f.write(
                    json.dumps(
                        {
                            "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                            "from_iteration": resumed or 0,
                            "iterations": iterations,
                            "git_commit": provenance()["git_commit"],
                        }
                    )
                    + "\n"
                )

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
                print(
                    f"[{cfg.env.name} / {cfg.method.name} / seed {seed}] final evaluation: J of the "
                    f"{'mean action' if deterministic else 'trained policy'} ({int(m_final)} rollouts per θ node)",
                    flush=True,
                )
            ev = ExpectedReturn(
                lambda b, o=offset: eval_env(b, o),
                variable,
                max_steps=horizon,
                rollouts_per_node=int(m_final),
                max_nodes=int(cfg.final_eval.max_nodes),
                seed=seed + offset,
                deterministic=deterministic,
            )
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
            "provenance": {**provenance(), "resumes": len(read_json_lines(run_dir / "resume_log.jsonl"))},
            "config": OmegaConf.to_container(cfg, resolve=True),
        }
        _write_atomic(summary_path, json.dumps(summary, indent=2))
        print(
            f"[{cfg.env.name} / {cfg.method.name} / seed {seed}] final J = {summary['final_J']:.1f} "
            f"± {summary['final_J_error']:.1f} (mean action {summary['final_J_mean_action']:.1f}), "
            f"{summary['env_steps']} env steps, {summary['wall_s']:.0f} s -> {run_dir}"
        )
        return summary
    finally:
        if trainer is not None:
            trainer.shutdown()
            close_logger(trainer.logger)
        lock.release()
