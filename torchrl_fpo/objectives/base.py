"""OnPolicyLoss: what TRPOLoss and PPOLoss share, a θ-aware critic in return units, its fit, and GAE."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torch import distributions as D
from torch import nn
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value import GAE

from torchrl_fpo.models import ReturnScale

__all__ = ["OnPolicyLoss", "check_positive"]


def _episodes_as_rows(
    tensordict: TensorDictBase, keys: list, done_key: NestedKey = ("next", "done")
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


def _upgrade_value_scale(state_dict, prefix, *_):
    """A TRPOLoss state of the layout before the critic held its scale: ``value_loc`` / ``value_scale`` beside
    ``critic_network.module.<p>`` become ``critic_network.module.loc`` / ``.scale`` and ``.net.<p>`` (in place)."""
    old = prefix + "value_loc", prefix + "value_scale"
    if not all(k in state_dict for k in old):
        return
    head = prefix + "critic_network.module."
    for key in [k for k in state_dict if k.startswith(head)]:
        state_dict[head + "net." + key[len(head) :]] = state_dict.pop(key)
    state_dict[head + "loc"], state_dict[head + "scale"] = state_dict.pop(old[0]), state_dict.pop(old[1])


def check_positive(name, value, *, integer=False, allow_zero=False):
    """Raises ``ValueError`` naming ``name`` unless ``value`` is a positive (``allow_zero``: non-negative) finite
    number (``integer``: an int; a bool is refused)."""
    ok = isinstance(value, int) if integer else isinstance(value, (int, float)) and math.isfinite(value)
    if not ok or isinstance(value, bool) or (value < 0 if allow_zero else value <= 0):
        kind = "an int" if integer else "a finite number"
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be {kind} {bound}, got {value!r}")


class OnPolicyLoss(LossModule):
    """The critic and advantage side of an on-policy optimiser (:class:`~torchrl_fpo.objectives.TRPOLoss`,
    :class:`~torchrl_fpo.objectives.PPOLoss`); a subclass adds the policy update (``update_policy``,
    ``metrics_columns``).

    The critic's output is in return units, so TorchRL's value estimators
    (``GAE``, ``TD(λ)``) can use it as it is: its module is a
    :class:`~torchrl_fpo.models.ReturnScale`, an inner network predicting
    standardised values rescaled by the target location / scale that
    :meth:`fit_critic` sets from each batch before fitting (rllab's
    ``normalize_outputs``); a critic whose module is not one is wrapped in one, in
    place. It may read ``"theta"``; the actor must not.

    Args:
        actor_network: A ``ProbabilisticActor`` (Gaussian, e.g. ``IndependentNormal``).
        critic_network: A ``TensorDictModule`` writing ``"state_value"`` (e.g.
            :func:`~torchrl_fpo.models.make_critic`).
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
    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.GAE

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModule,
        *,
        gamma: float = 0.99,
        lmbda: float = 0.95,
        bootstrap_truncated: bool = False,
        normalize_advantage: bool = True,
        critic_lr: float = 1e-3,
        critic_epochs: int = 10,
        critic_minibatch: int = 256,
        theta_key: str = "theta",
    ):
        if not isinstance(actor_network, ProbabilisticTensorDictSequential):
            raise ValueError(
                f"actor_network must be a ProbabilisticActor / ProbabilisticTensorDictSequential, "
                f"got {type(actor_network).__name__}"
            )
        if not isinstance(critic_network, TensorDictModule) or isinstance(
            critic_network, ProbabilisticTensorDictSequential
        ):
            raise ValueError(
                f"critic_network must be a TensorDictModule writing a value (not a policy), got "
                f"{type(critic_network).__name__}"
            )
        if critic_network is actor_network or not critic_network.out_keys:
            raise ValueError("critic_network must be a separate value network with an out_key (e.g. 'state_value')")
        if isinstance(critic_network, TensorDictSequential) or not isinstance(
            getattr(critic_network, "module", None), nn.Module
        ):
            raise ValueError(
                f"critic_network must be a TensorDictModule over one torch module (its value is rescaled "
                f"to return units by a ReturnScale around it), got {type(critic_network).__name__}"
            )
        check_positive("critic_lr", critic_lr)
        check_positive("critic_epochs", critic_epochs, integer=True, allow_zero=True)
        check_positive("critic_minibatch", critic_minibatch, integer=True)
        for name, value, ok, interval in (
            ("gamma", gamma, lambda v: 0 < v <= 1, "(0, 1]"),
            ("lmbda", lmbda, lambda v: 0 <= v <= 1, "[0, 1]"),
        ):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not ok(value):
                raise ValueError(f"{name} must be a number in {interval}, got {value!r}")
        for name, value in (("bootstrap_truncated", bootstrap_truncated), ("normalize_advantage", normalize_advantage)):
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be a bool, got {value!r}")
        if theta_key in [k if isinstance(k, str) else k[-1] for k in actor_network.in_keys]:
            raise ValueError(
                f"actor_network must not read {theta_key!r}: the policy never sees the environment variable"
            )
        super().__init__()
        self.actor_network = actor_network
        self.critic_network = critic_network
        self.gamma = float(gamma)
        self.lmbda = float(lmbda)
        self.bootstrap_truncated = bootstrap_truncated
        self.normalize_advantage = normalize_advantage
        self.critic_epochs = critic_epochs
        self.critic_minibatch = critic_minibatch
        if not isinstance(critic_network.module, ReturnScale):
            critic_network.module = ReturnScale(critic_network.module)
        # run folders written before the critic held its scale: the loss's value_loc / value_scale move into it
        self._register_load_state_dict_pre_hook(_upgrade_value_scale)
        # foreach: the multi-tensor update, the same numbers as the per-parameter loop (tested) in fewer calls;
        # torch picks it only on accelerators by default
        self.critic_optimizer = torch.optim.Adam(self.critic_network.parameters(), lr=critic_lr, foreach=True)
        self.make_value_estimator()

    @property
    def return_scale(self) -> ReturnScale:
        """The critic's :class:`~torchrl_fpo.models.ReturnScale` (its target location and scale)."""
        return self.critic_network.module

    @property
    def in_keys(self) -> list:
        """What the loss reads from a batch: the actor's and critic's inputs (also of the next states, for the
        advantages), the behaviour policy's distribution parameters, the action, reward and done flags, and the
        optional per-sample weight."""
        keys = self.tensor_keys
        obs = list(dict.fromkeys([*self.actor_network.in_keys, *self.critic_network.in_keys]))
        return [
            *obs,
            *self.actor_network.dist_params_keys,
            keys.action,
            keys.weight,
            *[("next", k) for k in self.critic_network.in_keys],
            ("next", keys.reward),
            ("next", keys.done),
            ("next", keys.terminated),
        ]

    # -- checkpointing ----------------------------------------------------------------
    def get_extra_state(self) -> dict:
        """The critic optimiser's state (``state_dict()`` also holds both networks and the target
        location / scale buffers, so a loaded state resumes the critic's fit exactly)."""
        return {"critic_optimizer": self.critic_optimizer.state_dict()}

    def set_extra_state(self, state: dict) -> None:
        if not isinstance(state, dict) or "critic_optimizer" not in state:
            raise ValueError("state must hold 'critic_optimizer' (an on-policy loss's extra state)")
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])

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
            raise NotImplementedError(f"{type(self).__name__} supports ValueEstimators.GAE only, got {value_type}")
        hp = {"gamma": self.gamma, "lmbda": self.lmbda, **hyperparams}
        self._value_estimator = GAE(value_network=None, **hp)
        self._forward_value_estimator_keys()
        return self

    def value(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The critic's value (in return units)."""
        out = self.critic_network(tensordict.select(*self.critic_network.in_keys).copy())
        return out.get(self.critic_network.out_keys[0])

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
        rows = (
            _episodes_as_rows(tensordict, self._gae_keys(), ("next", self._value_estimator.tensor_keys.done))
            if tensordict.ndim == 1
            else None
        )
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
        return [keys.value, ("next", keys.value), ("next", keys.reward), ("next", keys.done), ("next", keys.terminated)]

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

    # -- critic ----------------------------------------------------------------------
    def _critic_loss(self, tensordict: TensorDictBase, target: torch.Tensor) -> torch.Tensor:
        scale = self.return_scale
        pred = scale.standardized(*[tensordict.get(k) for k in self.critic_network.in_keys])
        return ((pred - (target - scale.loc) / scale.scale) ** 2).mean()

    def fit_critic(self, tensordict: TensorDictBase, generator: torch.Generator | None = None) -> TensorDict:
        """Fits the critic to ``"value_target"``: resets the target location and
        scale to this batch's mean / std, then runs Adam on minibatches.

        Returns:
            A TensorDict with ``loss_critic_before`` and ``loss_critic`` (after).
        """
        # only what the critic reads and its target: each minibatch below indexes these keys, not the batch's all
        flat = tensordict.select(*self.critic_network.in_keys, self.tensor_keys.value_target).reshape(-1).detach()
        target = flat.get(self.tensor_keys.value_target)
        scale = self.return_scale
        with torch.no_grad():
            loss_before = self._critic_loss(flat, target)
            # re-standardise the targets to this batch (the network then refits to the new scale below)
            scale.rescale(target)
        n = flat.shape[0]
        # the critic's inputs indexed as tensors and its network called on them directly (what a TensorDictModule
        # does), the same numbers without a TensorDict per minibatch
        inputs = [flat.get(k) for k in self.critic_network.in_keys]
        scaled = (target - scale.loc) / scale.scale
        for _ in range(self.critic_epochs):
            # one gather per epoch, the minibatches slices of it: the same rows x[perm[i:j]] in the same order
            perm = torch.randperm(n, generator=generator)
            shuffled, shuffled_target = [x[perm] for x in inputs], scaled[perm]
            for i in range(0, n, self.critic_minibatch):
                j = i + self.critic_minibatch
                loss = ((scale.standardized(*[x[i:j] for x in shuffled]) - shuffled_target[i:j]) ** 2).mean()
                self.critic_optimizer.zero_grad()
                loss.backward()
                self.critic_optimizer.step()
        with torch.no_grad():
            loss_after = self._critic_loss(flat, target)
        return TensorDict({"loss_critic_before": loss_before, "loss_critic": loss_after}, batch_size=[])
