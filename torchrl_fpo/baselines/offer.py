"""OFFER (Ciosek & Whiteson, 2017): importance-sampled policy gradients with ψ moved to cut their variance.

θ is drawn from q_ψ; each episode's steps carry the importance weight ``w(θ) = p(θ) / q_ψ(θ)`` in the
policy step, so the surrogate's gradient stays an unbiased estimate of ∇J under p. ψ is moved after
every batch to reduce the estimator's second moment

    M(ψ) = E_{θ~q_ψ}[ w(θ)² ‖g_τ‖² ] = E_{θ~p}[ w(θ) ‖g_τ‖² ],

where g_τ is one episode's policy-gradient estimate. Differentiating under the integral,
``∇_ψ M = −E_{q_ψ}[ w² ‖g_τ‖² ∇_ψ log q_ψ(θ) ]``, so ``d = mean_τ[w² ‖g_τ‖² ∇_ψ log q_ψ(θ_τ)]``
is a stochastic *descent* direction for M. The step is a natural-gradient step on log M: its
gradient is ``−d / M̂`` with ``M̂ = mean_τ[w² ‖g_τ‖²]``, which makes it independent of the gradients'
units (they change by orders of magnitude during training), and it is preconditioned by the inverse
Fisher information F(ψ) of q_ψ (the Hessian of KL(q_ψ ‖ q_ψ') at ψ' = ψ), which makes it independent
of how ψ parametrises q (log M is steep in a binary ψ near 0, where q(rare) ≈ ψ is tiny):

    ψ ← Proj(ψ + β · F(ψ)⁻¹ d / M̂),

Proj clipping ψ to its bounds shrunk by ``margin`` of their width on each side (q_ψ must keep every θ
possible for the weights to exist). The paper ran OFFER on HalfCheetah SRE; it applies wherever
∇_ψ log q_ψ exists, which autograd gives for the binary discrete θ and the Beta family alike, and for a
product of them (its F the block-diagonal of the parts').
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from torchrl_fpo.baselines.epopt import episode_returns
from torchrl_fpo.processors import BatchProcessor
from torchrl_fpo.schedules import PsiSchedule, ScheduleContext
from torchrl_fpo.variables import DiscreteVariable, EnvVariable, ProductVariable

__all__ = ["OFFER", "fisher_information", "score_function", "second_moment_step"]


def _thetas(variable: EnvVariable, theta: torch.Tensor) -> torch.Tensor:
    """θ of n episodes as the variable's densities take them: ``[n]`` for a scalar θ, ``[n, theta_dim]`` otherwise."""
    d = variable.theta_dim
    theta = theta.to(torch.float64)
    return theta.reshape(-1) if d == 1 else theta.reshape(-1, d)


def score_function(variable: EnvVariable, psi: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
    """∇_ψ log q_ψ(θ) for each θ (``[n, psi_dim]``), by autograd through the proposal (one Jacobian)."""
    theta = _thetas(variable, theta)
    psi = psi.detach().to(torch.float64)
    values, index = torch.unique(theta, dim=0, return_inverse=True)  # discrete θ: a few values, many episodes
    grad = torch.func.grad(lambda p, t: variable.proposal(p, validate=False).log_prob(t.unsqueeze(0)).sum())
    return torch.stack([grad(psi, v) for v in values])[index]


def fisher_information(variable: EnvVariable, psi: torch.Tensor) -> torch.Tensor:
    """F(ψ) of q_ψ, ``[psi_dim, psi_dim]``: the Hessian in ψ' of KL(q_ψ ‖ q_ψ') at ψ' = ψ (for a product of
    independent parts, the block-diagonal of the parts' F)."""
    from torch import distributions as D

    psi = psi.detach().to(torch.float64)
    if isinstance(variable, ProductVariable):
        blocks = [
            fisher_information(part, piece)
            for part, piece in zip(variable.parts, variable.split_psi(psi))
            if part.psi_dim
        ]
        return torch.block_diag(*blocks)
    if isinstance(variable, DiscreteVariable):  # KL between the categoricals, written out (differentiable)

        def kl(p):
            a, b = variable.probs_of(psi, validate=False), variable.probs_of(p, validate=False)
            return (a * (torch.log(a) - torch.log(b))).sum()
    else:

        def kl(p):
            return D.kl_divergence(variable.proposal(psi, validate=False), variable.proposal(p, validate=False))

    return torch.func.hessian(kl)(psi)


def second_moment_step(
    variable: EnvVariable, psi: torch.Tensor, theta: torch.Tensor, sq_norms: torch.Tensor, beta: float, margin: float
) -> tuple[torch.Tensor, float, torch.Tensor]:
    """One OFFER update from episodes with environment variables ``theta`` drawn from q_ψ and squared
    gradient norms ``sq_norms``: ``(new ψ, M̂, F⁻¹ d / M̂)`` (see the module docstring)."""
    theta = _thetas(variable, theta)
    w = torch.exp(variable.prior.log_prob(theta) - variable.proposal(psi).log_prob(theta))
    terms = w**2 * sq_norms.reshape(-1).to(torch.float64)
    m_hat = terms.mean()
    grad = (terms.unsqueeze(-1) * score_function(variable, psi, theta)).mean(0) / m_hat.clamp_min(1e-300)
    direction = torch.linalg.solve(fisher_information(variable, psi), grad)
    lo, hi = variable.psi_bounds.to(torch.float64)
    width = hi - lo
    new = torch.minimum(torch.maximum(psi + beta * direction, lo + margin * width), hi - margin * width)
    return new, float(m_hat), direction


class OFFER(PsiSchedule, BatchProcessor):
    """OFFER: a ψ schedule and a batch processor in one object (the trainer uses it as both).

    Args:
        variable: θ's variable: a binary :class:`DiscreteVariable`, a continuous family whose
            proposal is differentiable in ψ (the Beta of the cliff walker), or a product of them.
        beta: The natural-gradient step size on log M (default 0.05).
        margin: ψ stays this fraction of its range inside its bounds.
        psi0: The first ψ (default: the true ψ, so OFFER starts as Naive).
        theta_key: The batch entry holding θ.
    """

    def __init__(
        self, variable: EnvVariable, beta: float = 0.05, margin: float = 0.01, psi0=None, theta_key: str = "theta"
    ):
        PsiSchedule.__init__(self, variable)
        self.theta_key = theta_key
        if variable.psi_dim == 0:
            raise ValueError(f"OFFER needs a ψ to adapt; {variable!r} has none")
        if not variable.psi_is_box:
            raise ValueError(
                f"OFFER needs a box ψ domain (a discrete θ with two values, ψ a probability); {variable!r} "
                "has a ψ on a simplex, which would need a projection onto it"
            )
        for name, value, low, high in (("beta", beta, 0, math.inf), ("margin", margin, 0, 0.5)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not low < value < high:
                raise ValueError(f"{name} must be a number in ({low}, {high}), got {value!r}")
        self.beta = float(beta)
        self.margin = float(margin)
        psi = variable.true_psi if psi0 is None else variable.validate_psi(psi0, "psi0")
        lo, hi = variable.psi_bounds.to(torch.float64)
        inner_lo, inner_hi = lo + self.margin * (hi - lo), hi - self.margin * (hi - lo)
        if ((psi < inner_lo) | (psi > inner_hi)).any():
            raise ValueError(
                f"psi0 {psi.tolist()} must lie within the bounds shrunk by margin: "
                f"[{inner_lo.tolist()}, {inner_hi.tolist()}]"
            )
        self.psi = psi.clone()
        self._actor = None
        self._loss = None
        self._diag: dict[str, float] = {}

    # -- the loop's seams ----------------------------------------------------------------
    def bind(self, actor, loss) -> None:
        self._actor, self._loss = actor, loss

    def propose(self, context: ScheduleContext) -> torch.Tensor:
        return self.psi.clone()

    def _episode_sq_norms(self, batch: TensorDictBase, episode: torch.Tensor) -> torch.Tensor:
        """‖g_τ‖² per episode, g_τ = ∇ Σ_{t∈τ} log π(a_t|s_t) Â_t (Â normalised as the TRPO step does)."""
        loss, actor = self._loss, self._actor
        params = [p for p in actor.parameters() if p.requires_grad]
        adv = loss.policy_advantage(batch).detach().reshape(-1)
        bounds = torch.cumsum(torch.bincount(episode), 0).tolist()
        out, start = [], 0
        for end in bounds:
            lp = loss.action_log_prob(batch[start:end])
            g = torch.autograd.grad((lp.reshape(-1) * adv[start:end]).sum(), params, allow_unused=True)
            out.append(sum(float((x**2).sum()) for x in g if x is not None))
            start = end
        return torch.tensor(out, dtype=torch.float64)

    def process(self, batch: TensorDictBase, context: ScheduleContext) -> TensorDictBase:
        if self._loss is None:
            raise RuntimeError("OFFER.process needs the actor and loss: FPOTrainer binds them (bind(actor, loss))")
        _, episode = episode_returns(batch)
        starts = torch.ones_like(episode, dtype=torch.bool)
        starts[1:] = episode[1:] != episode[:-1]
        theta = batch.get(self.theta_key)
        theta = _thetas(self.variable, theta.reshape(-1, theta.shape[-1])[starts])
        psi = self.psi
        w = torch.exp(self.variable.prior.log_prob(theta) - self.variable.proposal(psi).log_prob(theta))
        batch.set("weight", w[episode].to(torch.float32).reshape(*batch.shape, 1))
        sq = self._episode_sq_norms(batch, episode)
        self.psi, m_hat, direction = second_moment_step(self.variable, psi, theta, sq, self.beta, self.margin)
        self._diag = {
            "offer_second_moment": m_hat,
            "offer_weight_mean": float(w.mean()),
            "offer_weight_max": float(w.max()),
            "offer_direction_norm": float(direction.norm()),
            "offer_episodes": float(theta.shape[0]),
        }
        return batch

    def diagnostics(self) -> dict[str, float]:
        return dict(self._diag)

    # -- state -----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"psi": self.psi.tolist()}

    def load_state_dict(self, state: dict) -> None:
        if set(state) != {"psi"}:
            raise ValueError(f"an OFFER state holds 'psi', got keys {sorted(state)}")
        self.psi = self.variable.validate_psi(state["psi"], "the saved psi")

    def __repr__(self) -> str:
        return f"OFFER(beta={self.beta}, margin={self.margin}, psi={self.psi.tolist()})"
