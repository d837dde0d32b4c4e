"""The FPO loop, written once for every method.

    evaluate π_0                               → context_0 (iteration 0, its rollouts)
    for n = 1..N:
        ψ_{n-1} = schedule.propose(context_{n-1})
        processor.before_collect(sampler, context_{n-1})
        batch   = whole episodes with π_{n-1}, θ ~ q_ψ at every reset
        processor.after_collect(sampler, context_{n-1})
        advantages (GAE) on the whole batch
        policy batch = processor.process(batch, context_{n-1})   # reweight / filter (Enum, EPOpt, OFFER)
        π_n     = the policy update (TRPO, PPO, ...) on the policy batch; critic fitted on the whole batch
        observation normalisers (if any) updated with the batch's observations
        J(π_n)  = ExpectedReturn(π_n)          → context_n   (every `eval_every` iterations and the last)
        schedule.observe(ψ_{n-1}, context_{n-1}, J(π_n))         (after each estimate)

A method is a :class:`~torchrl_fpo.schedules.PsiSchedule` and optionally a
:class:`BatchProcessor`; nothing else in the loop changes.
"""

from __future__ import annotations

import json
import math
import time
from typing import Callable

import torch
from tensordict import TensorDictBase
from torchrl.envs import Compose, TransformedEnv
from tqdm.auto import tqdm

from torchrl_fpo.collectors import EpisodeBatchCollector
from torchrl_fpo.evaluation import ExpectedReturn, ExpectedReturnResult
from torchrl_fpo.normalization import normalizers_of
from torchrl_fpo.processors import BatchProcessor
from torchrl_fpo.protocols import PolicyOptimizer, SupportsClose, check_policy_optimizer, supports
from torchrl_fpo.schedules import PsiSchedule, ScheduleContext
from torchrl_fpo.transforms import SampleEnvVariable

__all__ = ["FPOTrainer"]


class FPOTrainer:
    """Runs the loop of the module docstring.

    Args:
        env: The training env, a ``TransformedEnv`` whose transform is (or contains)
            a :class:`SampleEnvVariable`.
        actor: The policy the loss optimises.
        loss: The policy optimiser built on ``actor``: a :class:`~torchrl_fpo.objectives.TRPOLoss`,
            :class:`~torchrl_fpo.objectives.PPOLoss` or anything with the members of
            :class:`~torchrl_fpo.protocols.PolicyOptimizer`.
        schedule: The ψ strategy.
        evaluator: The :class:`ExpectedReturn` used after every update.
        iterations: N.
        batch_size: Steps per training batch (whole episodes).
        horizon: The env's episode length limit.
        processor: Optional :class:`BatchProcessor`. A schedule that is itself a
            ``BatchProcessor`` (OFFER) serves as the processor when none is given.
        logger: Optional TorchRL logger; every metric is logged as a scalar.
        on_iteration: Optional callback receiving each metrics row (a dict).
        progress: Show a tqdm bar.
        label: The bar's label (the recipe gives ``<env>/<method>/seed<k>``, so parallel runs tell apart).
        seed: Seeds torch's global RNG (action sampling) and the critic's minibatches.
        eval_every: Estimate J after every ``eval_every``-th update (and the last); the
            rows in between log J as NaN and the context keeps the last estimate. Must
            be 1 for a schedule with ``needs_evaluation`` (BO observes J every iteration).
    """

    def __init__(
        self,
        *,
        env: TransformedEnv,
        actor,
        loss: PolicyOptimizer,
        schedule: PsiSchedule,
        evaluator: ExpectedReturn,
        iterations: int,
        batch_size: int,
        horizon: int,
        processor: BatchProcessor | None = None,
        logger=None,
        on_iteration: Callable[[dict], None] | None = None,
        progress: bool = True,
        seed: int = 0,
        eval_every: int = 1,
        label: str = "FPO",
    ):
        check_policy_optimizer(loss, "loss")
        if loss.actor_network is not actor:
            raise ValueError("loss must optimise actor (loss.actor_network is another module)")
        if not isinstance(schedule, PsiSchedule):
            raise ValueError(f"schedule must be a PsiSchedule, got {type(schedule).__name__}")
        if not callable(evaluator):
            raise ValueError(
                f"evaluator must be an ExpectedReturn (or a callable policy -> ExpectedReturnResult), "
                f"got {type(evaluator).__name__}"
            )
        if not isinstance(iterations, int) or iterations < 0:
            raise ValueError(f"iterations must be an int >= 0, got {iterations!r}")
        self.sampler = _find_sampler(env)
        _check_actor_reads(actor, env)
        self.env = env
        self.actor = actor
        self.loss = loss
        self.schedule = schedule
        self.evaluator = evaluator
        if not isinstance(eval_every, int) or isinstance(eval_every, bool) or eval_every < 1:
            raise ValueError(f"eval_every must be an int >= 1, got {eval_every!r}")
        if schedule.needs_evaluation and eval_every != 1:
            raise ValueError(
                f"eval_every must be 1 with {type(schedule).__name__}, which observes J after every "
                f"update; got {eval_every}"
            )
        self.iterations = iterations
        self.eval_every = eval_every
        if processor is None and isinstance(schedule, BatchProcessor):
            processor = schedule  # one object that picks ψ and reweights the batch (OFFER)
        self.processor = processor if processor is not None else BatchProcessor()
        self.processor.bind(actor, loss)
        self.logger = logger
        self.on_iteration = on_iteration
        self.progress = progress
        self.label = str(label)
        self.seed = int(seed)
        torch.manual_seed(self.seed)
        self.critic_generator = torch.Generator().manual_seed(self.seed)
        self.collector = EpisodeBatchCollector(env, actor, batch_size, horizon)
        # observation normalisers in the actor / critic: updated once per iteration, after the update
        self.normalizers = normalizers_of(actor, loss.critic_network)
        self.history: list[dict] = []
        self.context: ScheduleContext | None = None
        self._env_steps = 0
        self._eval_steps = 0
        self._node_keys: list[str] = []  # the per-θ columns, NaN in rows without an estimate
        self._wall_before = 0.0  # training seconds of earlier processes (a resumed run)
        self._clock: float | None = None
        self._shut_down = False

    @property
    def iteration(self) -> int:
        """The index n of the current policy π_n (0 before any update)."""
        return 0 if self.context is None else self.context.iteration

    def _evaluate(self, iteration: int) -> ExpectedReturnResult:
        ev = self.evaluator(self.actor)
        if not math.isfinite(ev.value):
            _check_finite(ev.rollouts, iteration, "the J-rollouts")
            raise ValueError(f"iteration {iteration}: the J estimate is {ev.value} (not finite)")
        return ev

    def _wall(self) -> float:
        return self._wall_before + (time.perf_counter() - self._clock)

    def start(self) -> None:
        """Estimates J(π_0) (the first context) unless the run already has a context (resumed)."""
        if self._clock is None:
            self._clock = time.perf_counter()
        if self.context is not None:
            return
        ev = self._evaluate(0)
        self._eval_steps = ev.num_steps
        self.context = ScheduleContext(0, self.iterations, ev)
        self._node_keys = list(ev.per_node())

    def step(self) -> dict:
        """One iteration of the loop: ψ, a batch, the policy update, J (when due), the schedule's observation.

        Returns:
            The iteration's metrics row (also appended to :attr:`history` and logged).
        """
        self.start()
        ctx = self.context
        n = ctx.iteration + 1
        if n > self.iterations:
            raise RuntimeError(f"the run has finished its {self.iterations} iterations")
        t0 = time.perf_counter()
        psi = self.variable.validate_psi(self.schedule.propose(ctx), "the schedule's psi")
        t_sched = time.perf_counter()
        self.sampler.set_psi(psi)
        self.processor.before_collect(self.sampler, ctx)
        batch = self.collector.collect()
        self.processor.after_collect(self.sampler, ctx)
        _check_finite(batch, n, "the training batch")
        t_collect = time.perf_counter()
        self.loss.compute_advantage(batch)
        policy_batch = self.processor.process(batch, ctx)
        step = self.loss.update_policy(policy_batch, generator=self.critic_generator)
        critic = self.loss.fit_critic(batch, generator=self.critic_generator)
        for norm in self.normalizers:  # the next batch and the J-rollouts below see the new statistics
            norm.update(batch.get(norm.in_key))
        t_update = time.perf_counter()
        evaluated = n % self.eval_every == 0 or n == self.iterations
        ev = self._evaluate(n) if evaluated else ctx.evaluation
        t_eval = time.perf_counter()
        if evaluated:
            self.schedule.observe(psi, ctx, ev.value)
        t_observe = time.perf_counter()
        self.context = ScheduleContext(n, self.iterations, ev)
        self._env_steps += batch.shape[0]
        episodes = int(batch.get(("next", "done")).sum())
        terminated = batch.get(("next", "terminated"), None)
        if evaluated:
            self._eval_steps += ev.num_steps
            nodes = ev.per_node()  # discrete θ: R̂, episode length (and velocity) per θ_l
        else:
            nodes = dict.fromkeys(self._node_keys, math.nan)
        row = {
            "iteration": n,
            "env_steps": self._env_steps,
            "eval_steps": self._eval_steps,
            "J": ev.value if evaluated else math.nan,
            "J_error": ev.error if evaluated else math.nan,
            **nodes,
            **{name: float(v) for name, v in zip(self.variable.psi_names, psi)},
            **{c: float(step[c]) for c in self.loss.metrics_columns},
            "batch_steps": batch.shape[0],
            "batch_episodes": episodes,
            "batch_return": float(batch.get(("next", "reward")).sum()) / max(episodes, 1),
            "batch_terminated": float(terminated.sum()) / max(episodes, 1) if terminated is not None else math.nan,
            "loss_critic": float(critic["loss_critic"]),
            "collect_s": t_collect - t_sched,
            "update_s": t_update - t_collect,
            "eval_s": t_eval - t_update,
            "schedule_s": (t_sched - t0) + (t_observe - t_eval),
            **self.schedule.diagnostics(),
            **self.processor.diagnostics(),
            "wall_s": self._wall(),
        }
        self.history.append(row)
        self.log_row(row)
        if self.on_iteration is not None:
            self.on_iteration(row)
        return row

    def log_row(self, row: dict) -> None:
        """Writes one metrics row to the logger (NaN entries, iterations without an estimate, are skipped)."""
        log_metrics_row(self.logger, row)

    def train(self) -> list[dict]:
        """Runs the remaining iterations (all of them, or those after a loaded state) and returns the history."""
        self.start()
        bar = tqdm(
            total=self.iterations,
            initial=self.iteration,
            disable=not self.progress,
            desc=self.label,
            dynamic_ncols=True,
        )
        try:
            while self.iteration < self.iterations:
                row = self.step()
                bar.update(1)
                # the last estimate, and the optimiser's first column (TRPO's and PPO's: the KL of the update)
                first = self.loss.metrics_columns[:1]
                bar.set_postfix(J=f"{self.context.evaluation.value:.1f}", **{c: f"{row[c]:.4f}" for c in first})
        finally:
            bar.close()
        return self.history

    # -- checkpointing -------------------------------------------------------------------
    def state_dict(self) -> dict:
        """The loop's own state: the iteration's context (with the J-rollouts the next fingerprint needs),
        the step counters, the metrics rows, the critic's minibatch generator and the training time so far.

        The other parts keep their own (:meth:`checkpoint_components`). Before :meth:`start` (no J estimate yet)
        the state is that of a fresh loop, ``{"fresh": True, "critic_generator": ...}``, which loads back as one."""
        if self.context is None:
            return {"fresh": True, "critic_generator": self.critic_generator.get_state()}
        return {
            "iteration": self.context.iteration,
            "num_iterations": self.iterations,
            "evaluation": self.context.evaluation.state_dict(),
            "env_steps": self._env_steps,
            "eval_steps": self._eval_steps,
            "node_keys": list(self._node_keys),
            "history": json.dumps(self.history),  # ints stay ints, floats (NaN too) round-trip exactly
            "critic_generator": self.critic_generator.get_state(),
            "wall_s": self._wall() if self._clock is not None else self._wall_before,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restores a :meth:`state_dict`; the run continues at iteration ``state["iteration"] + 1``.

        ``iterations`` may be larger than the saved run's (an extended run); a schedule with
        ``depends_on_num_iterations`` (BO: its GP input n/N) then continues on the new N.
        """
        if state.get("fresh") is True and set(state) == {"fresh", "critic_generator"}:  # before start()
            self.context, self._env_steps, self._eval_steps, self._node_keys, self.history = None, 0, 0, [], []
            self.critic_generator.set_state(state["critic_generator"])
            self._wall_before, self._clock = 0.0, None
            return
        keys = {
            "iteration",
            "num_iterations",
            "evaluation",
            "env_steps",
            "eval_steps",
            "node_keys",
            "history",
            "critic_generator",
            "wall_s",
        }
        if set(state) != keys:
            raise ValueError(f"a trainer state holds {sorted(keys)}, got keys {sorted(state)}")
        n = int(state["iteration"])
        if n > self.iterations:
            raise ValueError(f"iterations ({self.iterations}) is below the {n} iterations the saved run has done")
        history = json.loads(state["history"])
        if len(history) != n:
            raise ValueError(f"the saved history has {len(history)} rows for iteration {n}")
        self.context = ScheduleContext(n, self.iterations, ExpectedReturnResult.from_state_dict(state["evaluation"]))
        self._env_steps, self._eval_steps = int(state["env_steps"]), int(state["eval_steps"])
        self._node_keys = list(state["node_keys"])
        self.history = history
        self.critic_generator.set_state(state["critic_generator"])
        self._wall_before, self._clock = float(state["wall_s"]), None

    def checkpoint_components(self) -> dict[str, object]:
        """Every stateful part of the run, by name, each with ``state_dict`` / ``load_state_dict``: this
        loop, the loss (actor, critic, their buffers and the critic's optimiser), the training env's
        transforms (the θ sampler) and base env (its random state), the schedule, the processor and the
        J estimator. Process-global RNGs are not included (:mod:`torchrl_fpo.runs` adds them)."""
        return {
            "trainer": self,
            "loss": self.loss,
            "env_transform": self.env.transform,
            "env": self.env.base_env,
            "schedule": self.schedule,
            "processor": self.processor,
            "evaluator": self.evaluator,
        }

    @property
    def variable(self):
        return self.sampler.variable

    def shutdown(self, close_env: bool = True):
        """Stops the collector and closes the J estimator's envs (no worker outlives the run); idempotent.

        Args:
            close_env: Also close the training env passed as ``env`` (and its worker processes, if any). Pass
                ``False`` to keep using that env after training; closing it is then yours to do.
        """
        if self._shut_down:
            return
        self._shut_down = True
        try:
            self.collector.shutdown(close_env=close_env)
        finally:
            if supports(self.evaluator, SupportsClose):  # ExpectedReturn; a custom evaluator may have nothing to close
                self.evaluator.close()


def log_metrics_row(logger, row: dict) -> None:
    """Writes a metrics row's scalars to a TorchRL logger at step ``row["iteration"]`` (NaN entries skipped)."""
    if logger is None:
        return
    for k, v in row.items():
        if k != "iteration" and not (isinstance(v, float) and math.isnan(v)):
            logger.log_scalar(k, v, step=row["iteration"])


def _check_actor_reads(actor, env) -> None:
    """A dry run of the actor on a fake step of the env: a mismatch is reported here, naming the shapes."""
    fake = env.fake_tensordict()
    try:
        with torch.no_grad():
            out = actor(fake.select(*actor.in_keys, strict=False).clone())
    except (RuntimeError, KeyError, ValueError) as err:
        shapes = {str(k): tuple(fake.get(k).shape) for k in actor.in_keys if k in fake.keys(True)}
        raise ValueError(
            f"actor cannot act on this env's observations {shapes} (in_keys {actor.in_keys}): "
            f"{type(err).__name__}: {err}"
        ) from err
    action, expected = out.get("action", None), tuple(env.action_spec.shape)
    if action is not None and tuple(action.shape) != expected:
        raise ValueError(
            f"actor writes actions of shape {tuple(action.shape)}, the env's action spec has shape "
            f"{expected} (batch dims, then the action's): the policy's output size must match the env"
        )


def _check_finite(td: TensorDictBase, iteration: int, what: str) -> None:
    """Raises naming the entry if a float entry of ``td`` holds NaN or inf (the env produced it)."""
    for key, value in td.items(include_nested=True, leaves_only=True):
        if value.dtype.is_floating_point and not torch.isfinite(value).all():
            name = key if isinstance(key, str) else "/".join(key)
            raise ValueError(
                f"iteration {iteration}: {what} has non-finite values in {name!r} "
                f"({int((~torch.isfinite(value)).sum())} of {value.numel()}): check the env"
            )


def _find_sampler(env) -> SampleEnvVariable:
    if not isinstance(env, TransformedEnv):
        raise ValueError(f"env must be a TransformedEnv with a SampleEnvVariable, got {type(env).__name__}")
    t = env.transform
    candidates = list(t) if isinstance(t, Compose) else [t]
    for c in candidates:
        if isinstance(c, SampleEnvVariable):
            return c
    raise ValueError("env has no SampleEnvVariable transform: build it with make_env or add one")
