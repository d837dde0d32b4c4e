"""Policy and critic constructors: rllab's Gaussian MLP policy and a θ-aware value MLP."""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import (
    AddStateIndependentNormalScale,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    TensorDictModuleBase,
)
from tensordict.nn.probabilistic import InteractionType, interaction_type
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor

from torchrl_fpo.normalization import RunningObservationNorm

__all__ = [
    "ConcatMLP",
    "GaussianHead",
    "GaussianSampler",
    "ReturnScale",
    "sampling_policy",
    "is_plain_gaussian",
    "TimeToGo",
    "make_actor",
    "make_critic",
    "make_obs_norm",
    "make_models",
    "MODEL_OPTIONS",
    "count_parameters",
]

_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


def _activation(name: str):
    if name not in _ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {name!r}")
    return _ACTIVATIONS[name]


def _check_hidden(hidden) -> tuple[int, ...]:
    hidden = tuple(hidden)
    if not all(isinstance(h, int) and h > 0 for h in hidden):
        raise ValueError(f"hidden sizes must be positive ints, got {hidden}")
    return hidden


def make_actor(
    env: EnvBase,
    hidden: Sequence[int] = (5, 5),
    activation: str = "tanh",
    init_log_std: float = 0.0,
    obs_key: str = "observation",
    obs_norm: nn.Module | None = None,
) -> ProbabilisticActor:
    """A Gaussian policy: an MLP for the mean and a state-independent log-std.

    The policy reads only ``obs_key`` (never ``"theta"``) and writes
    ``"loc"``, ``"scale"`` and ``"action"``. On the cliff walker with
    ``hidden=(5, 5)`` it has 47 parameters, as in the paper. ``obs_norm`` (e.g. a
    :class:`~torchrl_fpo.normalization.RunningObservationNorm`) is applied to the
    observation before the MLP; it adds no trainable parameters.
    """
    spec = env.action_spec
    if not spec.dtype.is_floating_point or type(spec).__name__ not in (
        "Bounded",
        "Unbounded",
        "BoundedContinuous",
        "UnboundedContinuous",
    ):
        raise ValueError(
            f"make_actor builds a Gaussian policy for a continuous action space; the env's action spec is "
            f"{type(spec).__name__} of dtype {spec.dtype}"
        )
    obs_dim = env.observation_spec[obs_key].shape[-1]
    act_dim = spec.shape[-1]
    _check_norm(obs_norm, obs_dim, "obs_norm")
    net = nn.Sequential(
        *([obs_norm] if obs_norm is not None else []),
        MLP(
            in_features=obs_dim,
            out_features=act_dim,
            num_cells=list(_check_hidden(hidden)),
            activation_class=_activation(activation),
        ),
        AddStateIndependentNormalScale(act_dim, init_value=float(init_log_std)),
    )
    module = GaussianHead(net, obs_key)
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        out_keys=["action"],
        distribution_class=IndependentNormal,
        spec=env.action_spec_unbatched if hasattr(env, "action_spec_unbatched") else None,
        return_log_prob=False,
    )


class GaussianHead(TensorDictModuleBase):
    """Writes ``"loc"`` and ``"scale"`` = ``net(td[obs_key])`` into the tensordict.

    The same as ``TensorDictModule(net, [obs_key], ["loc", "scale"])``, minus the
    generic output conversion that module runs per output tensor: this head is
    called at every env step.
    """

    def __init__(self, net: nn.Module, obs_key: str = "observation"):
        super().__init__()
        self.net = net
        self.in_keys = [obs_key]
        self.out_keys = ["loc", "scale"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loc, scale = self.net(tensordict.get(self.in_keys[0]))
        tensordict.set("loc", loc)
        tensordict.set("scale", scale)
        return tensordict


class GaussianSampler(TensorDictModuleBase):
    """The behaviour of a :func:`make_actor` policy in a collector, without its distribution object: the
    head writes ``loc`` / ``scale``, then ``action = loc + ε·scale`` with ``ε`` drawn as ``Normal.rsample``
    draws it (one ``normal_()`` of the global RNG, the same numbers as the actor's own sample) under
    ``ExplorationType.RANDOM``, ``action = loc`` under the deterministic types. The actor's parameters are
    shared, not copied. Built by :func:`sampling_policy` where it applies; any other interaction type is
    left to the actor itself.

    A policy call per env step: the distribution and the probabilistic module's dispatch cost about as much
    as the network itself (``benchmarks/results/collection.md``).
    """

    def __init__(self, actor: ProbabilisticActor):
        super().__init__()
        self.actor = actor
        self.head = actor.module[0]
        self.in_keys = list(actor.in_keys)
        self.out_keys = list(actor.out_keys)
        self.action_key = actor.module[-1].out_keys[0]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mode = interaction_type()
        if mode not in (
            InteractionType.RANDOM,
            InteractionType.DETERMINISTIC,
            InteractionType.MODE,
            InteractionType.MEAN,
        ):
            return self.actor(tensordict)
        tensordict = self.head(tensordict)
        loc, scale = tensordict.get("loc"), tensordict.get("scale")
        if mode is InteractionType.RANDOM:
            eps = torch.empty(torch.broadcast_shapes(loc.shape, scale.shape), dtype=loc.dtype).normal_()
            tensordict.set(self.action_key, loc + eps * scale)
        else:
            tensordict.set(self.action_key, loc)
        return tensordict


def is_plain_gaussian(policy: ProbabilisticTensorDictSequential) -> bool:
    """True when the policy's distribution is a Normal parameterised by ``loc`` / ``scale`` (mean = loc)."""
    from tensordict.nn import ProbabilisticTensorDictModule
    from torch import distributions as D
    from torchrl.modules import IndependentNormal

    head = policy.module[-1]
    if not isinstance(head, ProbabilisticTensorDictModule) or sorted(head.in_keys) != ["loc", "scale"]:
        return False
    cls = head.distribution_class
    if cls is IndependentNormal:
        return not head.distribution_kwargs.get("tanh_loc", False)
    return cls is D.Normal


def sampling_policy(policy):
    """``policy`` as a collector should call it: a :class:`GaussianSampler` over it if it is a
    :func:`make_actor` policy (a ``GaussianHead`` then an untransformed Normal of ``loc`` / ``scale``, no
    log-probability written, no generator of its own), else ``policy`` itself."""
    if (
        not isinstance(policy, ProbabilisticActor)
        or len(policy.module) != 2
        or not isinstance(policy.module[0], GaussianHead)
        or not is_plain_gaussian(policy)
    ):
        return policy
    prob = policy.module[1]
    if (
        prob.return_log_prob
        or prob.num_samples is not None
        or getattr(prob, "_generator", None) is not None
        or getattr(prob, "_generator_key", None) is not None
        or getattr(prob, "safe", False)
    ):
        return policy
    return GaussianSampler(policy)


def _check_norm(norm, dim: int, name: str) -> None:
    if norm is None:
        return
    if not isinstance(norm, nn.Module):
        raise ValueError(
            f"{name} must be an nn.Module (e.g. RunningObservationNorm) or None, got {type(norm).__name__}"
        )
    if getattr(norm, "dim", dim) != dim:
        raise ValueError(f"{name} normalises {norm.dim} features but the observation has {dim}")


def make_critic(
    env: EnvBase,
    hidden: Sequence[int] = (64, 64),
    activation: str = "tanh",
    in_keys: Sequence[str] = ("observation", "theta"),
    obs_norm: nn.Module | None = None,
    time_horizon: int | None = None,
    time_key: str = "step_count",
) -> TensorDictModule:
    """A value MLP over the concatenation of ``in_keys`` (by default the observation and θ).

    Args:
        obs_norm: Applied to the ``"observation"`` input (the policy's normaliser, shared).
        time_horizon: If given, the critic also reads ``time_key`` (the step index t within the
            episode, e.g. from TorchRL's ``StepCounter``) as the feature ``(H − t) / H``: the
            value of a finite-horizon return depends on the time left. Only the critic gets it.
    """
    in_keys = list(in_keys)
    if time_horizon is not None:
        if isinstance(time_horizon, bool) or not isinstance(time_horizon, int) or time_horizon < 1:
            raise ValueError(
                f"time_horizon must be a positive int (the episode length H) or None, got {time_horizon!r}"
            )
        if time_key in in_keys:
            raise ValueError(f"in_keys already holds {time_key!r}; with time_horizon the critic adds it itself")
        in_keys.append(time_key)
    spec = env.observation_spec
    missing = [k for k in in_keys if k not in spec.keys()]
    if missing:
        hint = " (append torchrl.envs.StepCounter() to the env for the time feature)" if time_key in missing else ""
        raise ValueError(f"in_keys {missing} are not in the env's observation spec (has {list(spec.keys())}){hint}")
    in_dim = sum(spec[k].shape[-1] for k in in_keys)
    if obs_norm is not None:
        if "observation" not in in_keys:
            raise ValueError("obs_norm needs 'observation' among the critic's in_keys")
        _check_norm(obs_norm, spec["observation"].shape[-1], "obs_norm")
    transforms = [obs_norm if k == "observation" else None for k in in_keys]
    if time_horizon is not None:
        transforms[-1] = TimeToGo(time_horizon)
    net = ConcatMLP(in_dim, hidden, activation, transforms if any(t is not None for t in transforms) else None)
    return TensorDictModule(ReturnScale(net), in_keys=in_keys, out_keys=["state_value"])


class ReturnScale(nn.Module):
    """A value network whose output is in return units, ``loc + scale · net(x)``, where ``net`` predicts
    standardised values (rllab's ``normalize_outputs``).

    ``loc`` and ``scale`` are buffers: the critic fit (:meth:`~torchrl_fpo.objectives.TRPOLoss.fit_critic`)
    sets them to each batch's target mean and standard deviation and fits ``net`` on the standardised targets
    (:meth:`standardized`). Anything that reads the critic, TorchRL's ``GAE`` or ``TD(λ)`` included, sees values
    in return units.
    """

    def __init__(self, net: nn.Module):
        super().__init__()
        if not isinstance(net, nn.Module):
            raise ValueError(f"net must be a torch.nn.Module, got {type(net).__name__}")
        self.net = net
        self.register_buffer("loc", torch.zeros(()))
        self.register_buffer("scale", torch.ones(()))

    def standardized(self, *xs: torch.Tensor) -> torch.Tensor:
        """The network's own output: the value in units of the last fit's target scale about its mean."""
        return self.net(*xs)

    def forward(self, *xs: torch.Tensor) -> torch.Tensor:
        return self.net(*xs) * self.scale + self.loc

    @torch.no_grad()
    def rescale(self, target: torch.Tensor) -> None:
        """Sets ``loc`` / ``scale`` to ``target``'s mean and standard deviation (at least 1e-6; 1 for one value)."""
        self.loc.copy_(target.mean())
        self.scale.copy_(target.std().clamp_min(1e-6) if target.numel() > 1 else torch.ones(()))


class TimeToGo(nn.Module):
    """Maps the step index t to the fraction of the episode left, ``(H − t) / H``."""

    def __init__(self, horizon: int):
        super().__init__()
        self.horizon = int(horizon)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return (self.horizon - t.to(torch.float32)) / self.horizon

    def extra_repr(self) -> str:
        return f"horizon={self.horizon}"


class ConcatMLP(nn.Module):
    """An MLP on the concatenation of its inputs (cast to float32), one output.

    ``transforms`` holds one module or ``None`` per input, applied to that input first.
    """

    def __init__(self, in_dim: int, hidden: Sequence[int], activation: str = "tanh", transforms=None):
        super().__init__()
        self.mlp = MLP(
            in_features=in_dim,
            out_features=1,
            num_cells=list(_check_hidden(hidden)),
            activation_class=_activation(activation),
        )
        self.transforms = nn.ModuleList([t if t is not None else nn.Identity() for t in transforms or []])

    def forward(self, *xs: torch.Tensor) -> torch.Tensor:
        if self.transforms:
            xs = [t(x) for t, x in zip(self.transforms, xs)]
        return self.mlp(torch.cat([x.to(torch.float32) for x in xs], -1))


def make_obs_norm(env: EnvBase, enabled: bool, clip: float = 10.0, obs_key: str = "observation"):
    """A :class:`RunningObservationNorm` for the env's ``obs_key`` if ``enabled``, else ``None``."""
    if not isinstance(enabled, bool):
        raise ValueError(f"obs_norm must be a bool, got {enabled!r}")
    if not enabled:
        return None
    return RunningObservationNorm(env.observation_spec[obs_key].shape[-1], in_key=obs_key, clip=clip)


def count_parameters(module: nn.Module) -> int:
    """Number of trainable scalars."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


#: The options of how the policy and critic are built (a run config's ``model`` group), with their types.
MODEL_OPTIONS = {"init_log_std": (int, float), "obs_norm": bool, "obs_norm_clip": (int, float), "critic_time": bool}


def _check_model_options(model: dict, name: str) -> None:
    if not isinstance(model, dict) or set(model) != set(MODEL_OPTIONS):
        got = sorted(model) if isinstance(model, dict) else type(model).__name__
        raise ValueError(f"{name} must hold {sorted(MODEL_OPTIONS)}, got {got}")
    for key, kind in MODEL_OPTIONS.items():
        v = model[key]
        if (isinstance(v, bool) and kind is not bool) or not isinstance(v, kind):
            what = "a bool" if kind is bool else "a number"
            raise ValueError(f"{name}.{key} must be {what}, got {v!r}")


def make_models(
    env: EnvBase, model: dict, policy: dict, critic: dict | None = None, horizon: int | None = None, name: str = "model"
) -> tuple[ProbabilisticActor, TensorDictModule | None]:
    """The policy and the critic a run config describes, sharing one observation normaliser.

    Args:
        env: The env (with ``"step_count"`` among its observations if ``model["critic_time"]``).
        model: The construction options, :data:`MODEL_OPTIONS` (``init_log_std``, ``obs_norm``, ``obs_norm_clip``,
            ``critic_time``).
        policy, critic: Keyword arguments of :func:`make_actor` / :func:`make_critic` (layers, activation, the
            critic's inputs); ``critic=None``: the policy only (a saved policy's rebuild).
        horizon: The episode length H (the critic's time feature).
        name: What errors call ``model`` (the recipe's config group).

    Returns:
        ``(actor, critic)``, the critic ``None`` where ``critic`` is.
    """
    _check_model_options(model, name)
    obs_norm = make_obs_norm(env, model["obs_norm"], float(model["obs_norm_clip"]))
    actor = make_actor(env, **policy, init_log_std=float(model["init_log_std"]), obs_norm=obs_norm)
    if critic is None:
        return actor, None
    if model["critic_time"] and (horizon is None or "step_count" not in env.observation_spec.keys()):
        raise ValueError(
            f"{name}.critic_time needs the episode length (horizon) and a 'step_count' observation "
            "(torchrl.envs.StepCounter)"
        )
    value = make_critic(env, **critic, obs_norm=obs_norm, time_horizon=horizon if model["critic_time"] else None)
    return actor, value
