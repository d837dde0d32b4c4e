"""ExpectedReturn: J(π) = E_{θ~p}[R(π, θ)] by enumeration or adaptive Gauss–Kronrod (the rules and the
adaptive quadrature are in :mod:`torchrl_fpo.quadrature`)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase, pad
from tensordict.nn import ProbabilisticTensorDictSequential
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.batched_envs import BatchedEnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from torchrl_fpo.models import GaussianHead, is_plain_gaussian
from torchrl_fpo.protocols import (
    PerThetaDiagnostic,
    SupportsNoiseGroups,
    SupportsStepArrays,
    per_theta_diagnostics,
    supports,
)
from torchrl_fpo.quadrature import (
    adaptive_gauss_kronrod,
    replicate_interval,
    sobol_rule,
    tensor_product_rule,
)
from torchrl_fpo.transforms import SampleEnvVariable
from torchrl_fpo.variables import EnvVariable, ProductVariable

__all__ = [
    "ExpectedReturn",
    "close_env_if_started",
    "ExpectedReturnResult",
    "first_episode_mask",
    "theta_tag",
    "theta_from_tag",
]


def first_episode_mask(done: torch.Tensor) -> torch.Tensor:
    """Marks each row's steps up to and including its first done.

    Args:
        done: A ``B x T`` or ``B x T x 1`` bool tensor (``("next", "done")``).

    Returns:
        A ``B x T`` bool tensor.
    """
    d = done.reshape(done.shape[0], done.shape[1]).to(torch.int64)
    return (d.cumsum(1) - d) == 0


def theta_tag(value) -> str:
    """A θ value as a metric-name tag: ``f"{value:g}"`` with ``-`` → ``m`` and ``.`` → ``p`` (``-0.5`` → ``m0p5``);
    a θ of several entries joins theirs with ``_`` (``(1, 0.2)`` → ``1_0p2``)."""
    t = torch.as_tensor(value).reshape(-1)
    return "_".join(f"{float(v):g}".replace("-", "m").replace(".", "p") for v in t.tolist())


def theta_from_tag(tag: str) -> float | tuple[float, ...]:
    """The inverse of :func:`theta_tag`: a float, or a tuple of floats for a θ of several entries."""
    values = tuple(float(t.replace("m", "-").replace("p", ".")) for t in tag.split("_"))
    return values[0] if len(values) == 1 else values


def close_env_if_started(env: EnvBase) -> None:
    """Closes ``env``, unless it is (or wraps) a TorchRL ``SerialEnv`` / ``ParallelEnv`` that never started or was
    closed already: those start lazily, at their first reset, and refuse to be closed before."""
    base = env
    while isinstance(base, TransformedEnv):
        base = base.base_env
    if isinstance(base, BatchedEnvBase) and base.is_closed:
        return
    if not getattr(env, "is_closed", False):
        env.close()


@dataclass
class ExpectedReturnResult:
    """What :class:`ExpectedReturn` returns.

    Attributes:
        value: The estimate of J(π).
        error: Its error estimate (Σ |K15 − G7| over the final intervals; for
            enumeration the standard error of the weighted mean).
        rollouts: All rollouts as a ``R x T`` TensorDict with a ``"mask"`` entry
            marking each row's episode steps (``T`` ≤ the horizon).
        num_steps: Number of episode steps in ``rollouts`` (``mask.sum()``).
        nodes: The θ of each node (enumeration: the support), ``K`` (``K x theta_dim`` for a
            :class:`~torchrl_fpo.variables.ProductVariable`).
        node_returns: Mean return at each node, ``K``.
        node_weights: Weight of each node in the estimate, ``K``.
        enumeration: True for an enumeration over a discrete support (rollouts node-major,
            ``m`` per node), False for quadrature or quasi-Monte Carlo.
        diagnostics: The per-θ figures the rollouts' env declares
            (:func:`~torchrl_fpo.protocols.per_theta_diagnostics`), which :meth:`per_node` reports.
    """

    value: float
    error: float
    rollouts: TensorDictBase
    num_steps: int
    nodes: torch.Tensor
    node_returns: torch.Tensor
    node_weights: torch.Tensor

    enumeration: bool = True
    diagnostics: tuple[PerThetaDiagnostic, ...] = ()

    def per_node(self, prefix: str = "") -> dict[str, float]:
        """Per-θ diagnostics of an enumeration estimate (discrete θ), as flat scalars.

        For each support value θ_l (tagged by :func:`theta_tag`):
        ``R_theta_<tag>`` the mean return R̂(θ_l), ``len_theta_<tag>`` the mean episode length
        (short episodes at one θ show its terminations, e.g. the Ant's fragile penalty), and
        ``<name>_theta_<tag>`` for each figure the task's env declares (:attr:`diagnostics`,
        :class:`~torchrl_fpo.protocols.PerThetaDiagnostic`; the MuJoCo tasks: ``v``, the mean forward
        velocity over the episodes' steps, and ``events``, the rare-event steps per episode).

        Args:
            prefix: Prepended to every key (e.g. ``"final_"``).

        Returns:
            A dict of floats; empty for a quadrature estimate (its nodes change from call to call).
        """
        if not self.enumeration:
            return {}
        K, R = self.nodes.shape[0], self.rollouts.shape[0]
        if R % K:
            raise ValueError(f"rollouts ({R} rows) are not a whole number per node ({K} nodes)")
        mask = self.rollouts.get("mask").to(torch.float64).reshape(K, R // K, -1)
        lengths = mask.sum(-1)  # ≥ 1: every episode has its first step
        figures = {}
        for d in self.diagnostics:
            x = self.rollouts.get(("next", d.key), None)
            if x is None:
                raise ValueError(
                    f"the task declares the per-θ figure {d.name!r} of the step entry {d.key!r}, "
                    "which its rollouts do not carry"
                )
            x = x.reshape(K, R // K, -1).to(torch.float64) * mask
            figures[d.name] = x.sum((1, 2)) / lengths.sum(1) if d.reduce == "step_mean" else x.sum(-1).mean(1)
        out = {}
        for node in range(K):
            tag = theta_tag(self.nodes[node])
            out[f"{prefix}R_theta_{tag}"] = float(self.node_returns[node])
            out[f"{prefix}len_theta_{tag}"] = float(lengths[node].mean())
            for name, values in figures.items():
                out[f"{prefix}{name}_theta_{tag}"] = float(values[node])
        return out

    def state_dict(self) -> dict:
        """The result as plain tensors and numbers (a checkpoint's copy; :meth:`from_state_dict` inverts it)."""
        return {
            "value": self.value,
            "error": self.error,
            "num_steps": self.num_steps,
            "enumeration": self.enumeration,
            "nodes": self.nodes.clone(),
            "node_returns": self.node_returns.clone(),
            "node_weights": self.node_weights.clone(),
            "rollouts": self.rollouts.to_dict(),
            "rollouts_batch_size": list(self.rollouts.batch_size),
            "diagnostics": [[d.name, d.key, d.reduce] for d in self.diagnostics],
        }

    @classmethod
    def from_state_dict(cls, state: dict) -> "ExpectedReturnResult":
        """The result :meth:`state_dict` describes (one written before results named their diagnostics reports
        only the return and the episode length per θ)."""
        missing = {
            "value",
            "error",
            "num_steps",
            "enumeration",
            "nodes",
            "node_returns",
            "node_weights",
            "rollouts",
            "rollouts_batch_size",
        } - set(state)
        if missing:
            raise ValueError(f"state is missing {sorted(missing)} (an ExpectedReturnResult state)")
        rollouts = TensorDict.from_dict(state["rollouts"], batch_size=torch.Size(state["rollouts_batch_size"]))
        return cls(
            float(state["value"]),
            float(state["error"]),
            rollouts,
            int(state["num_steps"]),
            state["nodes"].clone(),
            state["node_returns"].clone(),
            state["node_weights"].clone(),
            enumeration=bool(state["enumeration"]),
            diagnostics=tuple(PerThetaDiagnostic(*d) for d in state.get("diagnostics", ())),
        )


class ExpectedReturn:
    """Estimates J(π) under p(θ) with fresh, batched rollouts.

    Discrete θ: ``J = Σ_l p(θ_l)·R̂(θ_l)``, ``rollouts_per_node`` rollouts with θ
    fixed to each θ_l, all in one batched rollout. Continuous θ: adaptive G7–K15
    quadrature of ``∫ p(θ) R̂(θ) dθ``; each round evaluates the 15 nodes of one or
    two intervals in one batched rollout, and the interval with the largest
    ``|K15 − G7|`` is bisected until the total falls below ``tol`` or
    ``max_nodes`` is used.

    A :class:`~torchrl_fpo.variables.ProductVariable` θ = (θ_1, …, θ_k) of independent
    parts: its discrete parts are enumerated (every combination of their values) and
    its c continuous parts integrated by the tensor-product G7–K15 rule over their
    supports (15^c nodes per combination; the error estimate |K15⊗ − G7⊗|, the
    tensor-product Kronrod sum against the tensor-product Gauss sum: the integration
    error given the rollouts' common noise, not the noise itself) when c ≤ 3, and
    above that by randomised quasi-Monte Carlo: ``qmc_replicates`` independently
    scrambled Sobol sets of ``qmc_points`` points each, uniform on the support box and
    weighted by p(θ); the estimate is their mean and the error the half-width of its
    95 % Student-t confidence interval over the replicates (each replicate with noise
    streams of its own, so the interval covers the rollouts' noise too). ``product_rule`` picks
    the rule by hand. All of one estimate's nodes run in one batched rollout.

    Common random numbers: the rollouts with the same index at every node share
    their action noise and, where the env offers ``set_noise_groups`` (the cliff
    walker does), their env noise and initial state; every round of one estimate
    replays the same noise (the env's noise of a group depends on the seed, the
    group and the step only, not on the round's batch size), and each call draws
    a new seed.

    Args:
        make_env: ``make_env(batch_size) -> EnvBase``, a base env with that many rows
            in all (one batch dimension, or several, e.g. a ``ParallelEnv`` of batched
            envs) that accepts ``"theta"`` at reset (cached per batch size).
        variable: The task's θ.
        max_steps: The horizon (every episode ends by then).
        rollouts_per_node: m (default 5 for discrete θ, 2 for continuous).
        tol: Stop bisecting when the error estimate is ≤ tol (0: use the node budget).
        max_nodes: The node budget (a multiple of 15 minus 15 must be even: 15, 45, 75, ...).
        seed: Seed of the estimate seeds.
        deterministic: Evaluate the mean action instead of sampling.
        allow_truncation: Score episodes still running after ``max_steps`` as if they ended
            there; otherwise that is an error (``max_steps`` below the env's horizon).
        product_rule: For a ``ProductVariable`` with continuous parts: ``"auto"`` (tensor
            product up to 3 continuous parts, else QMC), ``"tensor"`` or ``"qmc"``.
        qmc_points, qmc_replicates: The QMC rule's points per replicate (a power of 2, for
            Sobol's balance) and replicates (≥ 2, for the confidence interval).
        theta_key: The reset entry the env reads θ from.
        lean: Where the base env offers ``step_arrays``
            (:class:`~torchrl_fpo.protocols.SupportsStepArrays`, the built-in MuJoCo tasks) and the policy is a
            :func:`~torchrl_fpo.models.make_actor` policy, step the env through ``step_arrays`` and call the
            policy's network directly, gathering each entry's steps as tensors: the same rollouts, without
            building, copying and stacking a TensorDict per step. ``False``: ``env.step`` and the policy
            module at every step (what any other env or policy gets).
    """

    def __init__(
        self,
        make_env: Callable[[int], EnvBase],
        variable: EnvVariable,
        *,
        max_steps: int,
        rollouts_per_node: int | None = None,
        tol: float = 0.0,
        max_nodes: int = 45,
        seed: int = 0,
        deterministic: bool = False,
        allow_truncation: bool = False,
        product_rule: str = "auto",
        qmc_points: int = 64,
        qmc_replicates: int = 4,
        theta_key: str = "theta",
        lean: bool = True,
    ):
        if not callable(make_env):
            raise ValueError(f"make_env must be callable (batch_size -> EnvBase), got {type(make_env).__name__}")
        if not isinstance(variable, EnvVariable):
            raise ValueError(f"variable must be an EnvVariable, got {type(variable).__name__}")
        if not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
        if rollouts_per_node is None:
            rollouts_per_node = 5 if variable.is_discrete else 2
        if not isinstance(rollouts_per_node, int) or rollouts_per_node < 1:
            raise ValueError(f"rollouts_per_node must be a positive int, got {rollouts_per_node!r}")
        if not tol >= 0:
            raise ValueError(f"tol must be >= 0, got {tol}")
        scalar_quadrature = not variable.is_discrete and not isinstance(variable, ProductVariable)
        if scalar_quadrature and (not isinstance(max_nodes, int) or max_nodes < 15 or (max_nodes - 15) % 30):
            raise ValueError(
                f"max_nodes must be 15 + 30·k (k ≥ 0: one interval, then two per bisection), got {max_nodes!r}"
            )
        if product_rule not in ("auto", "tensor", "qmc"):
            raise ValueError(f"product_rule must be 'auto', 'tensor' or 'qmc', got {product_rule!r}")
        if (
            isinstance(qmc_points, bool)
            or not isinstance(qmc_points, int)
            or qmc_points < 1
            or qmc_points & (qmc_points - 1)
        ):
            raise ValueError(
                f"qmc_points must be a power of 2 (Sobol points are balanced in those), got {qmc_points!r}"
            )
        if isinstance(qmc_replicates, bool) or not isinstance(qmc_replicates, int) or qmc_replicates < 2:
            raise ValueError(
                f"qmc_replicates must be an int >= 2 (the confidence interval needs two), got {qmc_replicates!r}"
            )
        self.make_env = make_env
        self.variable = variable
        self.max_steps = max_steps
        self.m = rollouts_per_node
        self.tol = float(tol)
        self.max_nodes = max_nodes
        self.deterministic = deterministic
        self.allow_truncation = bool(allow_truncation)
        self.product_rule, self.qmc_points, self.qmc_replicates = product_rule, qmc_points, qmc_replicates
        self.diagnostics: tuple[PerThetaDiagnostic, ...] = ()  # declared by the rollouts' env (set by rollout())
        self.theta_key = theta_key
        if not isinstance(lean, bool):
            raise ValueError(f"lean must be a bool, got {lean!r}")
        self.lean = lean
        self._seeds = torch.Generator().manual_seed(int(seed))
        self._envs: dict[int, TransformedEnv] = {}
        self._warned = False

    # -- state and lifetime --------------------------------------------------------
    def state_dict(self) -> dict:
        """The estimate-seed generator's state: every rollout's noise follows from it (the envs are reseeded
        at each rollout), so it is all that decides the next estimates."""
        return {"seeds": self._seeds.get_state()}

    def load_state_dict(self, state: dict) -> None:
        if not isinstance(state, dict) or "seeds" not in state:
            raise ValueError("state must hold 'seeds' (an ExpectedReturn state)")
        self._seeds.set_state(state["seeds"])

    def close(self) -> None:
        """Closes the rollout envs (and any worker processes they hold); later calls build new ones."""
        envs, self._envs = self._envs, {}
        errors = []
        for env in envs.values():
            try:
                close_env_if_started(env)
            except Exception as e:  # noqa: BLE001 - close every env, report the first failure
                errors.append(e)
        if errors:
            raise errors[0]

    # -- rollouts ------------------------------------------------------------------
    def _env(self, batch: int) -> TransformedEnv:
        if batch not in self._envs:
            base = self.make_env(batch)
            if base.batch_size.numel() != batch:
                raise ValueError(f"make_env({batch}) returned an env of batch size {tuple(base.batch_size)}")
            self._envs[batch] = TransformedEnv(base, SampleEnvVariable(self.variable, theta_key=self.theta_key))
        return self._envs[batch]

    def _action(self, policy, td: TensorDictBase, z: torch.Tensor | None) -> TensorDictBase:
        if isinstance(policy, ProbabilisticTensorDictSequential):
            action_key = policy.dist_sample_keys[0]
            if is_plain_gaussian(policy):
                # IndependentNormal / Normal with (loc, scale): build the action directly (no distribution object)
                td = policy.module[0](td) if len(policy.module) > 1 else td
                loc, scale = td.get("loc"), td.get("scale")
                td.set(action_key, loc if self.deterministic else loc + scale * z)
                return td
            dist = policy.get_dist(td)
            if self.deterministic:
                action = dist.mean
            else:
                if not self._warned:
                    warnings.warn(
                        f"ExpectedReturn: {type(dist).__name__} is not Gaussian, so action noise is not shared "
                        "across nodes",
                        stacklevel=3,
                    )
                    self._warned = True
                action = dist.sample()
            td.set(action_key, action)
            return td
        mode = ExplorationType.DETERMINISTIC if self.deterministic else ExplorationType.RANDOM
        with set_exploration_type(mode):
            return policy(td)

    def _first_action(self, policy, td: TensorDictBase, z: torch.Tensor | None) -> TensorDictBase:
        """The first action of a rollout: a policy that cannot read the env's observations is reported by name."""
        try:
            return self._action(policy, td, z)
        except (RuntimeError, KeyError) as err:
            keys = getattr(policy, "in_keys", None)
            shapes = {str(k): tuple(v.shape) for k, v in td.items() if k != self.theta_key and not k.startswith("_")}
            raise ValueError(
                f"the policy cannot act on the evaluation env's observations {shapes}"
                f"{f' (its in_keys {list(keys)})' if keys is not None else ''}: "
                f"{type(err).__name__}: {err}"
            ) from err

    @torch.no_grad()
    def rollout(self, policy, theta: torch.Tensor, seed: int, groups: torch.Tensor | None = None) -> TensorDictBase:
        """Runs one episode per row with θ fixed per row; rollout ``j`` of every node shares noise.

        Args:
            policy: The policy (a ``ProbabilisticActor`` or any TensorDict callable).
            theta: A ``K x m`` tensor of θ (K nodes, m rollouts each), ``K x m x theta_dim``
                for a θ of several entries.
            seed: The noise seed of this estimate.
            groups: A ``K x m`` integer tensor: the noise stream of each rollout (rollouts with the same id
                share their action noise and, where the env supports it, their env noise). Default: rollout
                ``j`` of every node is stream ``j``.

        Returns:
            A ``K·m x T`` TensorDict with ``"mask"``.
        """
        d = self.variable.theta_dim
        if theta.ndim == 2 and d == 1:
            theta = theta.unsqueeze(-1)
        if theta.ndim != 3 or theta.shape[-1] != d:
            raise ValueError(f"theta must have shape (K, m) or (K, m, {d}), got {tuple(theta.shape)}")
        K, m = theta.shape[:2]
        env = self._env(K * m)
        shape = env.batch_size
        if groups is None:
            groups = torch.arange(m).repeat(K)
        else:
            groups = torch.as_tensor(groups, dtype=torch.int64)
            if groups.shape != (K, m) or groups.min() < 0:
                raise ValueError(f"groups must be a ({K}, {m}) tensor of non-negative ids, got {tuple(groups.shape)}")
            groups = groups.reshape(-1)
        streams = int(groups.max()) + 1
        base = env.base_env
        self.diagnostics = per_theta_diagnostics(base)
        crn = supports(base, SupportsNoiseGroups)
        if crn:
            base.set_noise_groups(groups.reshape(shape))
        env.set_seed(seed)
        env.transform.fix(theta.reshape(*shape, d))
        gen = torch.Generator().manual_seed(seed)
        td = env.reset()
        act_shape = env.action_spec.shape[len(shape) :]

        def noise():
            if self.deterministic:
                return None
            return torch.randn((streams, *act_shape), generator=gen)[groups].reshape(*shape, *act_shape)

        net = self._lean_network(policy, env)
        if net is not None:
            out, alive = self._rollout_arrays(policy, env, td, net, noise)
        else:
            steps = []
            alive = torch.ones(K * m, dtype=torch.bool)
            for t in range(self.max_steps):
                z = noise()
                td = self._first_action(policy, td, z) if t == 0 else self._action(policy, td, z)
                if not alive.all():  # rows whose episode ended are not stepped (batched envs honour "_step")
                    td.set("_step", alive.reshape(shape))
                td = env.step(td)
                td.pop("_step", None)
                steps.append(td.copy())
                alive = alive & ~td.get(("next", "done")).reshape(-1)
                if not alive.any():
                    break
                td = step_mdp(td, keep_other=True)
            out = torch.stack(steps, dim=-1)
        if alive.any() and not self.allow_truncation:
            raise ValueError(
                f"max_steps={self.max_steps} ended {int(alive.sum())} of {K * m} episodes before they were "
                "done: set max_steps to the env's horizon, or allow_truncation=True to score them there"
            )
        out = out.reshape(K * m, out.shape[-1])
        out.set("mask", first_episode_mask(out.get(("next", "done"))))
        if crn:
            base.set_noise_groups(None)
        return out

    def _lean_network(self, policy, env: TransformedEnv):
        """The policy's network (observation -> (loc, scale)) when :meth:`rollout` can step ``env`` through
        ``step_arrays``: ``lean`` is on, the env has one batch dimension, its only transform is the θ sampler
        and its base env offers ``step_arrays``, and the policy is a :func:`~torchrl_fpo.models.make_actor`
        policy (a :class:`~torchrl_fpo.models.GaussianHead`, then a plain Normal); else ``None``."""
        if not self.lean or len(env.batch_size) != 1 or type(env.transform) is not SampleEnvVariable:
            return None
        if not supports(env.base_env, SupportsStepArrays):
            return None
        if (
            not isinstance(policy, ProbabilisticTensorDictSequential)
            or len(policy.module) != 2
            or not isinstance(policy.module[0], GaussianHead)
            or not is_plain_gaussian(policy)
        ):
            return None
        return policy.module[0].net

    def _rollout_arrays(self, policy, env: TransformedEnv, td: TensorDictBase, net, noise):
        """The rollout loop of :meth:`rollout` on ``env.base_env.step_arrays``: each step's entries as tensors,
        carried from step to step as ``step_mdp(keep_other=True)`` carries them (the step's entries but the
        reward, plus the earlier entries the step did not write, less the action), stacked once at the end.
        Returns the ``B x T`` rollout and the rows still running."""
        base = env.base_env
        obs_key = policy.module[0].in_keys[0]
        action_key = policy.dist_sample_keys[0]
        reward_keys = {k if isinstance(k, str) else k[0] for k in env.reward_keys}
        n = env.batch_size[0]
        alive = torch.ones(n, dtype=torch.bool)
        td = self._first_action(policy, td, noise())  # the first call through the module: bad inputs named
        root = dict(td.items(include_nested=True, leaves_only=True))
        roots, nexts = [], []
        for t in range(self.max_steps):
            if t > 0:
                loc, scale = net(root[obs_key])
                z = noise()
                root["loc"], root["scale"] = loc, scale
                root[action_key] = loc if z is None else loc + scale * z
            nxt = base.step_arrays(root[action_key])
            if self.theta_key not in nxt:  # what SampleEnvVariable adds at a step
                nxt[self.theta_key] = env.transform.theta
            roots.append(root)
            nexts.append(nxt)
            alive = alive & ~nxt["done"].reshape(-1)
            if not alive.any():
                break
            root = {k: v for k, v in root.items() if k != action_key and k not in nxt}
            root.update((k, v) for k, v in nxt.items() if k not in reward_keys)
        T = len(roots)
        out = TensorDict(batch_size=(n, T))
        for k in roots[0]:
            out.set(k, torch.stack([r[k] for r in roots], 1))
        for k in nexts[0]:
            out.set(("next", k), torch.stack([x[k] for x in nexts], 1))
        return out, alive

    # -- estimators ----------------------------------------------------------------
    def __call__(self, policy) -> ExpectedReturnResult:
        seed = int(torch.randint(0, 2**31 - 1, (1,), generator=self._seeds))
        if self.variable.is_discrete:
            return self._enumerate(policy, seed)
        if isinstance(self.variable, ProductVariable):
            return self._product(policy, seed)
        return self._quadrature(policy, seed)

    @staticmethod
    def episode_returns(td: TensorDictBase) -> torch.Tensor:
        """The return of the first episode of each row of a rollout (``K x T`` with ``"mask"``), float64: ``K``."""
        r = td.get(("next", "reward")).reshape(td.shape[0], td.shape[1])
        return (r * td.get("mask")).sum(1).to(torch.float64)

    def _enumerate(self, policy, seed: int) -> ExpectedReturnResult:
        support = self.variable.support
        d = self.variable.theta_dim
        K = support.values.shape[0]
        theta = support.values.to(torch.float32).reshape(K, 1, d).expand(K, self.m, d)
        td = self.rollout(policy, theta, seed)
        ret = self.episode_returns(td).reshape(K, self.m)
        p = support.probs.to(torch.float64)
        means = ret.mean(1)
        value = float((p * means).sum())
        var = ret.var(1, unbiased=True) / self.m if self.m > 1 else torch.zeros(K, dtype=torch.float64)
        error = float(torch.sqrt((p**2 * var).sum()))
        return ExpectedReturnResult(
            value, error, td, int(td.get("mask").sum()), support.values.clone(), means, p, diagnostics=self.diagnostics
        )

    def _quadrature(self, policy, seed: int) -> ExpectedReturnResult:
        lo, hi = self.variable.support
        prior = self.variable.prior
        tds, means = [], []

        def integrand(nodes):  # p(θ) · R̂(θ), one batched rollout per call (m rollouts per node)
            theta = nodes.to(torch.float32).reshape(-1, 1).expand(-1, self.m)
            tds.append(self.rollout(policy, theta, seed))
            means.append(self.episode_returns(tds[-1]).reshape(-1, self.m).mean(1))
            return prior.log_prob(nodes).exp() * means[-1]

        q = adaptive_gauss_kronrod(integrand, float(lo), float(hi), max_nodes=self.max_nodes, tol=self.tol)
        T = max(t.shape[1] for t in tds)
        rollouts = torch.cat([pad(t, [0, 0, 0, T - t.shape[1]]) if t.shape[1] < T else t for t in tds], 0)
        node_means = torch.cat([means[c][o : o + 15] for c, o in q.sources])
        weights = q.weights * prior.log_prob(q.nodes).exp()
        return ExpectedReturnResult(
            q.value,
            q.error,
            rollouts,
            int(rollouts.get("mask").sum()),
            q.nodes,
            node_means,
            weights,
            enumeration=False,
            diagnostics=self.diagnostics,
        )

    def _product(self, policy, seed: int) -> ExpectedReturnResult:
        """A ProductVariable with continuous parts: enumeration × tensor-product G7–K15, or × RQMC."""
        var = self.variable
        disc = [i for i, p in enumerate(var.parts) if p.is_discrete]
        cont = [i for i, p in enumerate(var.parts) if not p.is_discrete]
        if disc:
            supports = [var.parts[i].support for i in disc]
            d_values = torch.cartesian_prod(*[s.values.to(torch.float64) for s in supports]).reshape(-1, len(disc))
            d_probs = (
                torch.cartesian_prod(*[s.probs.to(torch.float64) for s in supports]).reshape(-1, len(disc)).prod(1)
            )
        else:
            d_values, d_probs = torch.zeros(1, 0, dtype=torch.float64), torch.ones(1, dtype=torch.float64)
        bounds = [tuple(float(v) for v in var.parts[i].support) for i in cont]
        priors = [var.parts[i].prior for i in cont]
        rule = self.product_rule if self.product_rule != "auto" else ("tensor" if len(cont) <= 3 else "qmc")

        def density(x):  # Π p_i(x_i) over the continuous parts, x: [n, c]
            return torch.stack([p.log_prob(x[:, j]) for j, p in enumerate(priors)], -1).sum(-1).exp()

        if rule == "tensor":
            x, wk, wg = tensor_product_rule(bounds)
            c_weights = torch.stack([wk, wg]) * density(x)  # [2, G]: Kronrod and Gauss weights times p
            groups = 1
        else:
            lo = torch.tensor([b[0] for b in bounds], dtype=torch.float64)
            hi = torch.tensor([b[1] for b in bounds], dtype=torch.float64)
            x, w = sobol_rule(lo, hi, self.qmc_points, self.qmc_replicates, seed)
            c_weights = (w * density(x)).unsqueeze(0)  # [1, R·n]
            groups = self.qmc_replicates
        L, G = d_values.shape[0], x.shape[0]
        nodes = torch.empty(L, G, var.theta_dim, dtype=torch.float64)
        if disc:
            nodes[:, :, disc] = d_values.unsqueeze(1).expand(L, G, len(disc))
        nodes[:, :, cont] = x.unsqueeze(0).expand(L, G, len(cont))
        nodes = nodes.reshape(L * G, var.theta_dim)
        weights = (d_probs.reshape(1, L, 1) * c_weights.unsqueeze(1)).reshape(c_weights.shape[0], L * G)
        theta = nodes.to(torch.float32).unsqueeze(1).expand(L * G, self.m, var.theta_dim)
        # the tensor rule shares rollout j's noise across all nodes (common random numbers); each QMC replicate
        # gets noise streams of its own, so the spread of the replicates includes the rollouts' noise
        replicate = torch.arange(G) // self.qmc_points if rule == "qmc" else torch.zeros(G, dtype=torch.int64)
        streams = (replicate.repeat(L).unsqueeze(1) * self.m + torch.arange(self.m)).reshape(L * G, self.m)
        td = self.rollout(policy, theta, seed, streams)
        means = self.episode_returns(td).reshape(L * G, self.m).mean(1)
        if rule == "tensor":
            value = float((weights[0] * means).sum())
            error = abs(value - float((weights[1] * means).sum()))
        else:
            per_rep = (weights[0] * means).reshape(L, groups, self.qmc_points).sum((0, 2))  # one estimate per replicate
            value, error = replicate_interval(per_rep)
            weights = weights / groups  # Σ w R̂ = the mean over replicates
        return ExpectedReturnResult(
            value,
            error,
            td,
            int(td.get("mask").sum()),
            nodes,
            means,
            weights[0],
            enumeration=False,
            diagnostics=self.diagnostics,
        )
