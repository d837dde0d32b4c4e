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
import sys
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import CSVLogger

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from torchrl_fpo.envs import make_base_env, make_env  # noqa: E402
from torchrl_fpo.evaluation import ExpectedReturn  # noqa: E402
from torchrl_fpo.models import count_parameters, make_actor, make_critic  # noqa: E402
from torchrl_fpo.objectives import TRPOLoss  # noqa: E402
from torchrl_fpo.trainer import FPOTrainer  # noqa: E402


def write_metrics(path: Path, rows: list[dict]) -> None:
    """Rewrites metrics.csv with every column any row has (rows are few; the file stays whole)."""
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, restval="")
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def run(cfg: DictConfig, run_dir: str | os.PathLike) -> dict:
    """Builds everything from ``cfg``, trains, evaluates, and writes the run folder. Returns the summary."""
    start = time.perf_counter()
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    seed = int(cfg.seed)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(seed)
    env_opts = OmegaConf.to_container(cfg.env.options, resolve=True)

    # 1. The training env: `num_envs` rows, θ ~ q_ψ drawn by SampleEnvVariable at every reset.
    env, variable = make_env(cfg.env.name, int(cfg.num_envs), seed=seed, **env_opts)

    # 2. Policy (never sees θ) and critic (sees θ), and the TRPO loss.
    actor = make_actor(env, **cfg.env.policy)
    critic = make_critic(env, **cfg.env.critic)
    loss = TRPOLoss(actor, critic, **cfg.env.trpo)

    # 3. J estimation with fresh rollouts under p(θ), on its own envs and seeds (env.eval_options override).
    overrides = cfg.env.get("eval_options")
    eval_opts = {**env_opts, **(OmegaConf.to_container(overrides, resolve=True) if overrides else {})}

    def eval_env(batch: int, seed_offset: int):
        return make_base_env(cfg.env.name, batch, seed=seed + seed_offset, **eval_opts)[0]

    horizon = int(cfg.env.horizon)
    evaluator = ExpectedReturn(lambda b: eval_env(b, 10_000), variable, max_steps=horizon,
                               seed=seed + 20_000, **cfg.eval)

    # 4. The method: a ψ schedule, and optionally a batch processor (Enum, EPOpt, OFFER).
    schedule = instantiate(cfg.method.schedule)(variable)
    processor = instantiate(cfg.method.processor) if cfg.method.get("processor") else None

    # 5. Train; metrics.csv is rewritten after every iteration so a killed run keeps its rows.
    logger = CSVLogger(exp_name="logs", log_dir=str(run_dir))
    rows: list[dict] = []

    def on_iteration(row):
        rows.append(row)
        write_metrics(run_dir / "metrics.csv", rows)

    trainer = FPOTrainer(env=env, actor=actor, loss=loss, schedule=schedule, evaluator=evaluator,
                         iterations=int(cfg.iterations), batch_size=int(cfg.batch_size), horizon=horizon,
                         processor=processor, logger=logger, on_iteration=on_iteration,
                         progress=bool(cfg.progress), seed=seed, eval_every=int(cfg.eval_every))
    trainer.train()
    trainer.shutdown()
    train_wall = time.perf_counter() - start

    # 6. Final evaluation: the policy as trained (stochastic) and its mean action, more rollouts.
    m_final = cfg.final_eval.rollouts_per_node or (50 if variable.is_discrete else 20)
    final = {}
    for name, deterministic, offset in (("final_J", False, 30_000), ("final_J_mean_action", True, 40_000)):
        ev = ExpectedReturn(lambda b, o=offset: eval_env(b, o), variable, max_steps=horizon,
                            rollouts_per_node=int(m_final), max_nodes=int(cfg.final_eval.max_nodes),
                            seed=seed + offset, deterministic=deterministic)
        res = ev(actor)
        final[name] = res.value
        final[f"{name}_error"] = res.error
        final[f"{name}_steps"] = res.num_steps
        if not deterministic:
            final["per_node"] = res.per_node("final_")  # discrete θ: the return, length, velocity per θ_l

    summary = {
        "env": cfg.env.name,
        "method": cfg.method.name,
        "seed": seed,
        "iterations": int(cfg.iterations),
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
        "config": OmegaConf.to_container(cfg, resolve=True),
    }
    with open(run_dir / "summary.json", "w") as f:
        json.dump(summary, f, indent=2)
    print(f"[{cfg.env.name} / {cfg.method.name} / seed {seed}] final J = {summary['final_J']:.1f} "
          f"± {summary['final_J_error']:.1f} (mean action {summary['final_J_mean_action']:.1f}), "
          f"{summary['env_steps']} env steps, {summary['wall_s']:.0f} s -> {run_dir}")
    return summary


@hydra.main(config_path="config", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_dir = cfg.output_dir or HydraConfig.get().runtime.output_dir
    run(cfg, run_dir)


if __name__ == "__main__":
    main()
