"""Every part of a run from its composed config (the recipe's ``train.yaml`` and its groups): the env and θ's
variable, the policy and critic (the ``model`` group), the policy optimiser (the ``optimizer`` group), the method's
ψ schedule and batch processor, the J estimator and the trainer, in a fixed order (the global seed first)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import StepCounter

from torchrl_fpo.envs import make_base_env, make_env
from torchrl_fpo.envs.registry import import_task_modules
from torchrl_fpo.evaluation import ExpectedReturn
from torchrl_fpo.models import count_parameters, make_models
from torchrl_fpo.protocols import check_policy_optimizer, missing_optimizer_methods
from torchrl_fpo.trainer import FPOTrainer

__all__ = ["Built", "build", "make_optimizer"]


# ALOQ trains without a policy optimiser; the default one (TRPO's, unused) is the only one it accepts
ALOQ_IGNORED_OPTIMIZER = "torchrl_fpo.objectives.TRPOLoss"


def make_optimizer(options: dict, actor, critic):
    """The policy optimiser of the ``optimizer`` config group: ``_target_`` (e.g. ``torchrl_fpo.objectives.TRPOLoss``)
    built on the actor and critic with the group's other options; errors name the option (``optimizer.<key>``)."""
    options = dict(options)
    target = options.pop("_target_", None)
    if not isinstance(target, str) or not target:
        raise ValueError(
            f"optimizer._target_ must name a policy optimiser class (e.g. torchrl_fpo.objectives.TRPOLoss), "
            f"got {target!r}"
        )
    try:
        cls = get_class(target)
    except Exception as err:
        raise ValueError(f"optimizer._target_: cannot import {target!r} ({err})") from None
    missing = missing_optimizer_methods(cls) if isinstance(cls, type) else ["(not a class)"]
    if missing:
        raise ValueError(
            f"optimizer._target_: {target} must be a policy optimiser (torchrl_fpo.protocols."
            f"PolicyOptimizer: TRPOLoss, PPOLoss or your own); it lacks {', '.join(missing)}"
        )
    try:
        loss = cls(actor, critic, **options)
    except (TypeError, ValueError) as err:  # name the recipe's option: optimizer.<key>
        key = next((k for k in options if str(err).startswith(k + " ")), None)
        raise ValueError(f"optimizer.{err}" if key else f"optimizer ({target}): {err}") from None
    check_policy_optimizer(loss, "optimizer")
    return loss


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
    actor, critic = make_models(
        env,
        model,
        OmegaConf.to_container(cfg.env.policy, resolve=True),
        OmegaConf.to_container(cfg.env.critic, resolve=True),
        horizon,
    )
    optimizer = OmegaConf.to_container(cfg.optimizer, resolve=True)
    if cfg.method.get("loop") == "aloq" and optimizer.get("_target_") != ALOQ_IGNORED_OPTIMIZER:
        raise ValueError(
            f"method={cfg.method.name} (ALOQ) has no policy optimiser: it searches the policy's "
            f"parameters by Bayesian optimisation itself, so optimizer._target_="
            f"{optimizer.get('_target_')!r} does not apply (leave optimizer at trpo or trpo_rllab)"
        )
    loss = make_optimizer(optimizer, actor, critic)

    # 3. J estimation with fresh rollouts under p(θ), on its own envs and seeds (env.eval_options override).
    overrides = cfg.env.get("eval_options")
    eval_opts = {**env_opts, **(OmegaConf.to_container(overrides, resolve=True) if overrides else {})}

    def eval_env(batch: int, seed_offset: int):
        return make_base_env(cfg.env.name, batch, seed=seed + seed_offset, **eval_opts)[0]

    evaluator = ExpectedReturn(
        lambda b: eval_env(b, 10_000), variable, max_steps=horizon, seed=seed + 20_000, **cfg.eval
    )

    # 4. The method: a ψ schedule, and optionally a batch processor (Enum, EPOpt, OFFER); or ALOQ's own loop.
    if cfg.method.get("loop") == "aloq":
        from torchrl_fpo.baselines import ALOQ, ALOQTrainer

        a = cfg.method.aloq
        dim = count_parameters(actor)
        aloq = ALOQ(
            variable,
            dim,
            bound=float(a.bound),
            init_points=int(a.init_points),
            quadrature_nodes=int(a.quadrature_nodes),
            theta_grid=int(a.theta_grid),
            num_restarts=int(a.num_restarts),
            raw_samples=int(a.raw_samples),
            seed=seed,
        )
        rollouts = ExpectedReturn(
            lambda b: eval_env(b, 50_000), variable, max_steps=horizon, rollouts_per_node=1, seed=seed + 60_000
        )
        trainer = ALOQTrainer(
            actor=actor,
            variable=variable,
            rollouts=rollouts,
            evaluator=evaluator,
            iterations=int(cfg.iterations),
            eval_every=int(cfg.eval_every),
            aloq=aloq,
            seed=seed,
            progress=bool(cfg.progress),
            on_iteration=on_iteration,
            label=f"{cfg.env.name}/{cfg.method.name}/seed{seed}",
        )
        env.close()
        return Built(trainer, actor, variable, eval_env, horizon)
    elif cfg.method.get("loop") is not None:
        raise ValueError(f"method.loop must be 'aloq' or absent (the FPO loop), got {cfg.method.loop!r}")
    schedule = instantiate(cfg.method.schedule)(variable)
    processor = instantiate(cfg.method.processor) if cfg.method.get("processor") else None

    trainer = FPOTrainer(
        env=env,
        actor=actor,
        loss=loss,
        schedule=schedule,
        evaluator=evaluator,
        iterations=int(cfg.iterations),
        batch_size=int(cfg.batch_size),
        horizon=horizon,
        processor=processor,
        logger=None,
        on_iteration=on_iteration,
        progress=bool(cfg.progress),
        seed=seed,
        eval_every=int(cfg.eval_every),
        label=f"{cfg.env.name}/{cfg.method.name}/seed{seed}",
    )
    return Built(trainer, actor, variable, eval_env, horizon)
