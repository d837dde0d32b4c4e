"""TRPOLoss: Trust Region Policy Optimisation (Schulman et al., 2015) as a TorchRL LossModule."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule

from torchrl_fpo.objectives.base import OnPolicyLoss, check_positive
from torchrl_fpo.objectives.functional import (
    conjugate_gradient,
    fisher_vector_product,
    flat_grad,
    flatten,
    unflatten_into,
)

__all__ = ["TRPOLoss"]


class TRPOLoss(OnPolicyLoss):
    """TRPO with a θ-aware critic trained on standardised targets.

    The policy step maximises the importance-weighted surrogate
    ``L(θ) = mean_i w_i · π_θ(a_i|s_i)/π_old(a_i|s_i) · Â_i`` subject to
    ``mean_i KL(π_old ‖ π_θ) ≤ max_kl``: the natural gradient ``s = F⁻¹∇L`` by
    conjugate gradient on Fisher-vector products, the step ``√(2δ / sᵀFs)·s``,
    then a backtracking line search that accepts the first fraction with
    ``L > L_old`` and ``KL ≤ max_kl``, or restores the old parameters.

    The critic, its fit and the advantages are :class:`~torchrl_fpo.objectives.OnPolicyLoss`'s (the critic in
    return units; TorchRL's GAE).

    The batch needs the behaviour policy's distribution parameters (``"loc"``,
    ``"scale"`` as written by a ``ProbabilisticActor``), ``"action"``, and
    ``"advantage"`` / ``"value_target"`` from :meth:`compute_advantage`.
    An optional ``"weight"`` entry (shape ``[*batch, 1]``) weights each sample's
    surrogate term (Enum, OFFER).

    Args:
        actor_network: A ``ProbabilisticActor`` (Gaussian, e.g. ``IndependentNormal``).
        critic_network: A ``TensorDictModule`` writing ``"state_value"`` (e.g.
            :func:`~torchrl_fpo.models.make_critic`).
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
        check_positive("max_kl", max_kl)
        check_positive("cg_iters", cg_iters, integer=True)
        check_positive("cg_damping", cg_damping, allow_zero=True)
        check_positive("max_backtracks", max_backtracks, integer=True)
        if (
            isinstance(backtrack_ratio, bool)
            or not isinstance(backtrack_ratio, (int, float))
            or not 0 < backtrack_ratio < 1
        ):
            raise ValueError(f"backtrack_ratio must be a number in (0, 1), got {backtrack_ratio!r}")
        super().__init__(
            actor_network,
            critic_network,
            gamma=gamma,
            lmbda=lmbda,
            bootstrap_truncated=bootstrap_truncated,
            normalize_advantage=normalize_advantage,
            critic_lr=critic_lr,
            critic_epochs=critic_epochs,
            critic_minibatch=critic_minibatch,
            theta_key=theta_key,
        )
        self.max_kl = float(max_kl)
        self.cg_iters = cg_iters
        self.cg_damping = float(cg_damping)
        self.backtrack_ratio = float(backtrack_ratio)
        self.max_backtracks = max_backtracks

    @property
    def out_keys(self) -> list:
        """What :meth:`forward` returns."""
        return ["loss_objective", "loss_critic", "kl", "entropy"]

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(max_kl={self.max_kl}, cg_iters={self.cg_iters}, cg_damping={self.cg_damping}, "
            f"gamma={self.gamma}, lmbda={self.lmbda}, bootstrap_truncated={self.bootstrap_truncated}, "
            f"critic_epochs={self.critic_epochs}, "
            f"critic_minibatch={self.critic_minibatch})"
        )

    # -- policy ----------------------------------------------------------------------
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
        td = tensordict.select(
            *self.actor_network.in_keys,
            *self.actor_network.dist_params_keys,
            self.tensor_keys.action,
            self.tensor_keys.advantage,
            *([self.tensor_keys.weight] if self.tensor_keys.weight in tensordict.keys(True) else []),
        ).detach()
        adv = self.policy_advantage(td).detach()
        old_dist = self.actor_network.build_dist_from_params(td.select(*self.actor_network.dist_params_keys))
        obs_td = td.select(*self.actor_network.in_keys)

        def surrogate_and_kl(with_grad: bool):
            with torch.set_grad_enabled(with_grad):
                new = self.actor_network.get_dist(obs_td.copy())
                return self._surrogate_terms(td, adv, old_dist, new), self._kl(old_dist, new).mean(), new

        surr_old, _, new = surrogate_and_kl(True)
        g = flat_grad(surr_old, params, retain_graph=True)
        diag = {
            "grad_norm": g.norm(),
            "kl": torch.zeros(()),
            "improvement": torch.zeros(()),
            "expected_improvement": torch.zeros(()),
            "step_fraction": torch.zeros(()),
            "accepted": torch.zeros((), dtype=torch.bool),
            "backtracks": torch.zeros((), dtype=torch.int64),
        }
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
                    diag.update(
                        kl=kl,
                        improvement=improvement,
                        step_fraction=torch.tensor(frac),
                        accepted=torch.ones((), dtype=torch.bool),
                        backtracks=torch.tensor(k),
                    )
                    return TensorDict(diag, batch_size=[])
            unflatten_into(old_params, params)
        diag["backtracks"] = torch.tensor(self.max_backtracks)
        return TensorDict(diag, batch_size=[])
