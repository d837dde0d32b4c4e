"""TRPOLoss: Trust Region Policy Optimisation (Schulman et al., 2015) as a TorchRL LossModule."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from tensordict.utils import NestedKey
from torch import distributions as D
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value import GAE

from torchrl_fpo.objectives.functional import conjugate_gradient, fisher_vector_product, flat_grad, flatten, unflatten_into

__all__ = ["TRPOLoss"]


def _episodes_as_rows(tensordict: TensorDictBase, keys: list, done_key: NestedKey = ("next", "done")
                      ) -> tuple[TensorDictBase, torch.Tensor, torch.Tensor] | None:
    """A ``[N]`` batch of whole episodes laid end to end (each ending with ``done_key``) as an
    ``[episodes, longest]`` TensorDict of ``keys``, zero-padded after each episode's end, with the
    ``(episode, step)`` index of every transition. ``None`` if the batch does not end with a done (a
    trajectory cut short: left to GAE as it is)."""
    done = tensordict.get(done_key).reshape(-1)
    n = done.numel()
    ends = done.nonzero().reshape(-1)
    if n == 0 or ends.numel() == 0 or int(ends[-1]) != n - 1:
        return None
    starts = torch.cat([ends.new_zeros(1), ends[:-1] + 1])
    lengths = ends - starts + 1
    episode = torch.repeat_interleave(torch.arange(lengths.numel()), lengths)
    step = torch.arange(n) - starts[episode]
    shape = (lengths.numel(), int(lengths.max()))
    padded = TensorDict({}, batch_size=shape)
    for key in dict.fromkeys(keys):  # the terminated key may be the done key
        value = tensordict.get(key)
        out = value.new_zeros(shape + value.shape[1:])
        out[episode, step] = value
        padded.set(key, out)
    return padded, episode, step


def _positive(name, value, *, integer=False, allow_zero=False):
    ok = isinstance(value, int) if integer else isinstance(value, (int, float)) and math.isfinite(value)
    if not ok or isinstance(value, bool) or (value < 0 if allow_zero else value <= 0):
        kind = "an int" if integer else "a finite number"
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be {kind} {bound}, got {value!r}")


class TRPOLoss(LossModule):
    """TRPO with a θ-aware critic trained on standardised targets.

    The policy step maximises the importance-weighted surrogate
    ``L(θ) = mean_i w_i · π_θ(a_i|s_i)/π_old(a_i|s_i) · Â_i`` subject to
    ``mean_i KL(π_old ‖ π_θ) ≤ max_kl``: the natural gradient ``s = F⁻¹∇L`` by
    conjugate gradient on Fisher-vector products, the step ``√(2δ / sᵀFs)·s``,
    then a backtracking line search that accepts the first fraction with
    ``L > L_old`` and ``KL ≤ max_kl``, or restores the old parameters.

    The critic predicts standardised values: :meth:`value` rescales its output
    by the running target location / scale, which :meth:`fit_critic` sets from
    each batch before fitting (rllab's ``normalize_outputs``). It may read
    ``"theta"``; the actor must not.

    The batch needs the behaviour policy's distribution parameters (``"loc"``,
    ``"scale"`` as written by a ``ProbabilisticActor``), ``"action"``, and
    ``"advantage"`` / ``"value_target"`` from :meth:`compute_advantage`.
    An optional ``"weight"`` entry (shape ``[*batch, 1]``) weights each sample's
    surrogate term (Enum, OFFER).

    Args:
        actor_network: A ``ProbabilisticActor`` (Gaussian, e.g. ``IndependentNormal``).
        critic_network: A ``TensorDictModule`` writing ``"state_value"``.
        max_kl: The trust region δ.
        cg_iters, cg_damping: Conjugate-gradient iterations and damping.
        backtrack_ratio, max_backtracks: Line search shrink factor and tries.
        gamma, lmbda: Discount and GAE λ.
        bootstrap_truncated: Whether a truncated (time-limit, not terminated) transition
            bootstraps from the critic's value of its next state. ``True`` treats the time
            limit as an interruption of an unending task; ``False`` treats it as the end of
            the objective, which is right where J is the sum of rewards up to the horizon
            (every task here): the return after the horizon is zero, not V(s_H).
        normalize_advantage: Centre and scale advantages per batch (rllab's ``center_adv``).
        critic_lr, critic_epochs, critic_minibatch: The critic's Adam fit per batch.
        theta_key: The entry holding θ, which the actor must not read.
    """

    @dataclass
    class _AcceptedKeys:
        advantage: NestedKey = "advantage"
        value_target: NestedKey = "value_target"
        value: NestedKey = "state_value"
        action: NestedKey = "action"
        weight: NestedKey = "weight"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"

    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.GAE
    #: what :meth:`update_policy` returns, the columns ``metrics.csv`` writes after ψ
    metrics_columns = ("kl", "step_fraction", "improvement")

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModule,
        *,
        max_kl: float = 0.01,
        cg_iters: int = 10,
        cg_damping: float = 0.1,
        backtrack_ratio: float = 0.8,
        max_backtracks: int = 15,
        gamma: float = 0.99,
        lmbda: float = 1.0,
        bootstrap_truncated: bool = True,
        normalize_advantage: bool = True,
        critic_lr: float = 1e-3,
        critic_epochs: int = 5,
        critic_minibatch: int = 256,
        theta_key: str = "theta",
    ):
        if not isinstance(actor_network, ProbabilisticTensorDictSequential):
            raise ValueError(
                f"actor_network must be a ProbabilisticActor / ProbabilisticTensorDictSequential, "
                f"got {type(actor_network).__name__}"
            )
        if not isinstance(critic_network, TensorDictModule) or isinstance(critic_network, ProbabilisticTensorDictSequential):
            raise ValueError(f"critic_network must be a TensorDictModule writing a value (not a policy), got "
                             f"{type(critic_network).__name__}")
        if critic_network is actor_network or not critic_network.out_keys:
            raise ValueError("critic_network must be a separate value network with an out_key (e.g. 'state_value')")
        _positive("max_kl", max_kl)
        _positive("cg_iters", cg_iters, integer=True)
        _positive("cg_damping", cg_damping, allow_zero=True)
        _positive("max_backtracks", max_backtracks, integer=True)
        _positive("critic_lr", critic_lr)
        _positive("critic_epochs", critic_epochs, integer=True, allow_zero=True)
        _positive("critic_minibatch", critic_minibatch, integer=True)
        for name, value, ok, interval in (("backtrack_ratio", backtrack_ratio, lambda v: 0 < v < 1, "(0, 1)"),
                                          ("gamma", gamma, lambda v: 0 < v <= 1, "(0, 1]"),
                                          ("lmbda", lmbda, lambda v: 0 <= v <= 1, "[0, 1]")):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not ok(value):
                raise ValueError(f"{name} must be a number in {interval}, got {value!r}")
        for name, value in (("bootstrap_truncated", bootstrap_truncated), ("normalize_advantage", normalize_advantage)):
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be a bool, got {value!r}")
        if theta_key in [k if isinstance(k, str) else k[-1] for k in actor_network.in_keys]:
            raise ValueError(f"actor_network must not read {theta_key!r}: the policy never sees the environment "
                             "variable")
        super().__init__()
        self.actor_network = actor_network
        self.critic_network = critic_network
        self.max_kl = float(max_kl)
        self.cg_iters = cg_iters
        self.cg_damping = float(cg_damping)
        self.backtrack_ratio = float(backtrack_ratio)
        self.max_backtracks = max_backtracks
        self.gamma = float(gamma)
        self.lmbda = float(lmbda)
        self.bootstrap_truncated = bootstrap_truncated
        self.normalize_advantage = normalize_advantage
        self.critic_epochs = critic_epochs
        self.critic_minibatch = critic_minibatch
        self.register_buffer("value_loc", torch.zeros(()))
        self.register_buffer("value_scale", torch.ones(()))
        # foreach: the multi-tensor update, the same numbers as the per-parameter loop (tested) in fewer calls;
        # torch picks it only on accelerators by default
        self.critic_optimizer = torch.optim.Adam(self.critic_network.parameters(), lr=critic_lr, foreach=True)
        self.make_value_estimator()

    # -- checkpointing ----------------------------------------------------------------
    def get_extra_state(self) -> dict:
        """The critic optimiser's state (``state_dict()`` also holds both networks and the target
        location / scale buffers, so a loaded state resumes the critic's fit exactly)."""
        return {"critic_optimizer": self.critic_optimizer.state_dict()}

    def set_extra_state(self, state: dict) -> None:
        if not isinstance(state, dict) or "critic_optimizer" not in state:
            raise ValueError("state must hold 'critic_optimizer' (a TRPOLoss extra state)")
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(max_kl={self.max_kl}, cg_iters={self.cg_iters}, cg_damping={self.cg_damping}, "
                f"gamma={self.gamma}, lmbda={self.lmbda}, bootstrap_truncated={self.bootstrap_truncated}, critic_epochs={self.critic_epochs}, "
                f"critic_minibatch={self.critic_minibatch})")

    # -- value estimation -----------------------------------------------------------
    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(
                advantage=self.tensor_keys.advantage,
                value_target=self.tensor_keys.value_target,
                value=self.tensor_keys.value,
                reward=self.tensor_keys.reward,
                done=self.tensor_keys.done,
                # without bootstrapping at truncation every episode end is terminal for GAE
                terminated=self.tensor_keys.terminated if self.bootstrap_truncated else self.tensor_keys.done,
            )

    def make_value_estimator(self, value_type: ValueEstimators = None, **hyperparams):
        """Only GAE is offered; its values come from :meth:`value` (see :meth:`compute_advantage`)."""
        value_type = self.default_value_estimator if value_type is None else value_type
        if value_type != ValueEstimators.GAE:
            raise NotImplementedError(f"TRPOLoss supports ValueEstimators.GAE only, got {value_type}")
        hp = {"gamma": self.gamma, "lmbda": self.lmbda, **hyperparams}
        self._value_estimator = GAE(value_network=None, **hp)
        self._forward_value_estimator_keys()
        return self

    def value(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The critic's value in return units (its standardised output rescaled)."""
        out = self.critic_network(tensordict.select(*self.critic_network.in_keys).copy())
        return out.get(self.critic_network.out_keys[0]) * self.value_scale + self.value_loc

    @torch.no_grad()
    def compute_advantage(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``"advantage"`` and ``"value_target"`` with GAE(γ, λ) in place.

        Works on ``[N]`` (trajectories concatenated, ``traj_format="cat"``) and
        ``[B, T]`` batches; a transition that is truncated (not terminated)
        bootstraps from the value of its next state if ``bootstrap_truncated``.
        """
        vkey = self.tensor_keys.value
        tensordict.set(vkey, self.value(tensordict))
        tensordict.set(("next", vkey), self.value(tensordict.get("next")))
        rows = (_episodes_as_rows(tensordict, self._gae_keys(), ("next", self._value_estimator.tensor_keys.done))
                if tensordict.ndim == 1 else None)
        if rows is None:
            self._value_estimator(tensordict)
            return tensordict
        # GAE's recursion runs over the time steps one by one: over the episodes laid out as rows it takes
        # as many steps as the longest episode instead of the whole batch, each step the same arithmetic
        padded, episode, step = rows
        self._value_estimator(padded)
        for key in (self.tensor_keys.advantage, self.tensor_keys.value_target):
            tensordict.set(key, padded.get(key)[episode, step])
        return tensordict

    def _gae_keys(self) -> list:
        keys = self._value_estimator.tensor_keys
        return [keys.value, ("next", keys.value), ("next", keys.reward), ("next", keys.done),
                ("next", keys.terminated)]

    # -- policy ----------------------------------------------------------------------
    def _dists(self, tensordict: TensorDictBase) -> tuple[D.Distribution, D.Distribution]:
        actor = self.actor_network
        old = actor.build_dist_from_params(tensordict.select(*actor.dist_params_keys))
        new = actor.get_dist(tensordict.select(*actor.in_keys).copy())
        return old, new

    def policy_advantage(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The batch's advantages as the policy step weighs them: centred and scaled per batch if
        ``normalize_advantage``."""
        adv = tensordict.get(self.tensor_keys.advantage, None)
        if adv is None:
            raise KeyError(
                f"the batch has no {self.tensor_keys.advantage!r} entry: call compute_advantage(batch) first"
            )
        if self.normalize_advantage and adv.numel() > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        return adv

    def action_log_prob(self, tensordict: TensorDictBase) -> torch.Tensor:
        """log π(a|s) of the batch's actions under the current policy (differentiable), summed over action
        dimensions."""
        dist = self.actor_network.get_dist(tensordict.select(*self.actor_network.in_keys).copy())
        return self._log_prob(dist, tensordict.get(self.tensor_keys.action))

    @staticmethod
    def _log_prob(dist: D.Distribution, action: torch.Tensor) -> torch.Tensor:
        lp = dist.log_prob(action)
        if lp.shape == action.shape and action.ndim > 1:  # a factorised Normal: sum over action dims
            lp = lp.sum(-1)
        return lp

    @staticmethod
    def _kl(old: D.Distribution, new: D.Distribution) -> torch.Tensor:
        kl = D.kl_divergence(old, new)
        loc_shape = getattr(old, "loc", None)
        if loc_shape is not None and kl.shape == loc_shape.shape and kl.ndim > 1:
            kl = kl.sum(-1)
        return kl

    def _surrogate_terms(self, tensordict, adv, old, new):
        action = tensordict.get(self.tensor_keys.action)
        ratio = torch.exp(self._log_prob(new, action) - self._log_prob(old, action).detach())
        terms = ratio * adv.reshape(ratio.shape)
        weight = tensordict.get(self.tensor_keys.weight, None)
        if weight is not None:
            terms = terms * weight.reshape(ratio.shape)
        return terms.mean()

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Evaluates the losses without stepping.

        Returns:
            A TensorDict with ``loss_objective`` (−surrogate), ``loss_critic``
            (MSE on standardised targets), ``kl`` (mean KL(π_old ‖ π)) and ``entropy``.
        """
        old, new = self._dists(tensordict)
        adv = self.policy_advantage(tensordict)
        surr = self._surrogate_terms(tensordict, adv, old, new)
        kl = self._kl(old, new).mean()
        out = TensorDict({"loss_objective": -surr, "kl": kl.detach()}, batch_size=[])
        try:
            out.set("entropy", new.entropy().mean().detach())
        except NotImplementedError:
            pass
        target = tensordict.get(self.tensor_keys.value_target, None)
        if target is not None:
            out.set("loss_critic", self._critic_loss(tensordict, target))
        return out

    def update_policy(self, tensordict: TensorDictBase, generator: torch.Generator | None = None) -> dict[str, float]:
        """:meth:`actor_step` (which draws nothing at random: ``generator`` is unused), its
        :attr:`metrics_columns` as floats."""
        step = self.actor_step(tensordict)
        return {c: float(step[c]) for c in self.metrics_columns}

    def actor_step(self, tensordict: TensorDictBase) -> TensorDict:
        """One natural-gradient step with backtracking line search, in place.

        Returns:
            A TensorDict of diagnostics: ``kl`` (of the accepted step, 0 if
            rejected), ``improvement`` (surrogate gain), ``expected_improvement``
            (first-order gain of the full step), ``step_fraction`` (0 if rejected),
            ``accepted``, ``backtracks`` and ``grad_norm``.
        """
        params = [p for p in self.actor_network.parameters() if p.requires_grad]
        old_params = flatten([p.detach() for p in params]).clone()
        td = tensordict.select(*self.actor_network.in_keys, *self.actor_network.dist_params_keys,
                               self.tensor_keys.action, self.tensor_keys.advantage,
                               *([self.tensor_keys.weight] if self.tensor_keys.weight in tensordict.keys(True) else [])).detach()
        adv = self.policy_advantage(td).detach()
        old_dist = self.actor_network.build_dist_from_params(td.select(*self.actor_network.dist_params_keys))
        obs_td = td.select(*self.actor_network.in_keys)

        def surrogate_and_kl(with_grad: bool):
            with torch.set_grad_enabled(with_grad):
                new = self.actor_network.get_dist(obs_td.copy())
                return self._surrogate_terms(td, adv, old_dist, new), self._kl(old_dist, new).mean(), new

        surr_old, _, new = surrogate_and_kl(True)
        g = flat_grad(surr_old, params, retain_graph=True)
        diag = {"grad_norm": g.norm(), "kl": torch.zeros(()), "improvement": torch.zeros(()),
                "expected_improvement": torch.zeros(()), "step_fraction": torch.zeros(()),
                "accepted": torch.zeros((), dtype=torch.bool), "backtracks": torch.zeros((), dtype=torch.int64)}
        if not torch.isfinite(g).all() or g.norm() == 0:
            return TensorDict(diag, batch_size=[])

        # Fisher-vector products: the Hessian of KL(π_old ‖ π_θ) at θ = θ_old is F.
        kl_self = self._kl(old_dist, new).mean()
        kl_grad = flat_grad(kl_self, params, create_graph=True)
        step_dir = conjugate_gradient(
            lambda v: fisher_vector_product(kl_grad, params, v, self.cg_damping), g.detach(), iters=self.cg_iters
        )
        shs = step_dir.dot(fisher_vector_product(kl_grad, params, step_dir, self.cg_damping))
        if not torch.isfinite(shs) or shs <= 0:
            return TensorDict(diag, batch_size=[])
        full_step = torch.sqrt(2 * self.max_kl / shs) * step_dir
        diag["expected_improvement"] = g.dot(full_step).detach()
        surr_old = surr_old.detach()
        with torch.no_grad():
            for k in range(self.max_backtracks):
                frac = self.backtrack_ratio**k
                unflatten_into(old_params + frac * full_step, params)
                surr, kl, _ = surrogate_and_kl(False)
                improvement = surr - surr_old
                if torch.isfinite(kl) and kl <= self.max_kl and improvement > 0:
                    diag.update(kl=kl, improvement=improvement, step_fraction=torch.tensor(frac),
                                accepted=torch.ones((), dtype=torch.bool), backtracks=torch.tensor(k))
                    return TensorDict(diag, batch_size=[])
            unflatten_into(old_params, params)
        diag["backtracks"] = torch.tensor(self.max_backtracks)
        return TensorDict(diag, batch_size=[])

    # -- critic ----------------------------------------------------------------------
    def _critic_loss(self, tensordict: TensorDictBase, target: torch.Tensor) -> torch.Tensor:
        out = self.critic_network(tensordict.select(*self.critic_network.in_keys).copy())
        pred = out.get(self.critic_network.out_keys[0])
        return ((pred - (target - self.value_loc) / self.value_scale) ** 2).mean()

    def fit_critic(self, tensordict: TensorDictBase, generator: torch.Generator | None = None) -> TensorDict:
        """Fits the critic to ``"value_target"``: resets the target location and
        scale to this batch's mean / std, then runs Adam on minibatches.

        Returns:
            A TensorDict with ``loss_critic_before`` and ``loss_critic`` (after).
        """
        # only what the critic reads and its target: each minibatch below indexes these keys, not the batch's all
        flat = tensordict.select(*self.critic_network.in_keys, self.tensor_keys.value_target).reshape(-1).detach()
        target = flat.get(self.tensor_keys.value_target)
        with torch.no_grad():
            loss_before = self._critic_loss(flat, target)
            # re-standardise the targets to this batch (the network then refits to the new scale below)
            self.value_loc.copy_(target.mean())
            self.value_scale.copy_(target.std().clamp_min(1e-6) if target.numel() > 1 else torch.ones(()))
        n = flat.shape[0]
        net = self.critic_network
        # a plain TensorDictModule computes module(*[td[k] for k in in_keys]): its inputs are indexed as tensors
        # and the module called on them directly, the same numbers without a TensorDict per minibatch
        direct = type(net) is TensorDictModule and len(net.out_keys) == 1
        if direct:
            inputs = [flat.get(k) for k in net.in_keys]
            scaled = (target - self.value_loc) / self.value_scale
        for _ in range(self.critic_epochs):
            perm = torch.randperm(n, generator=generator)
            for i in range(0, n, self.critic_minibatch):
                idx = perm[i : i + self.critic_minibatch]
                if direct:
                    loss = ((net.module(*[x[idx] for x in inputs]) - scaled[idx]) ** 2).mean()
                else:
                    mb = flat[idx]
                    loss = self._critic_loss(mb, mb.get(self.tensor_keys.value_target))
                self.critic_optimizer.zero_grad()
                loss.backward()
                self.critic_optimizer.step()
        with torch.no_grad():
            loss_after = self._critic_loss(flat, target)
        return TensorDict({"loss_critic_before": loss_before, "loss_critic": loss_after}, batch_size=[])
