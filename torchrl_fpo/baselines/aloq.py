"""ALOQ (Paul, Chatzilygeroudis, Ciosek, Mouret, Osborne & Whiteson, AAAI 2018): Bayesian optimisation
of the policy parameters with Bayesian quadrature over θ.

A GP models the return of one rollout, f(x, θ), over the policy's parameter vector x (in a box) and θ.
Its θ-marginal ``g(x) = E_{θ~p}[f(x, θ)] ≈ Σ_j w_j f(x, θ_j)`` (a quadrature rule for p(θ)) is a GP too:
mean ``Σ_j w_j μ(x, θ_j)``, variance ``wᵀ Σ(x) w`` with Σ(x) the posterior covariance of f at
``(x, θ_1..J)``. Each iteration

1. fits the GP (BoTorch ``SingleTaskGP``, its default priors) to the rollouts so far;
2. picks ``x`` maximising the expected improvement of g over the best posterior mean of g at the
   parameters tried so far;
3. picks ``θ`` (on a grid) to most reduce g(x)'s posterior variance by one more observation at (x, θ):
   the reduction is ``Cov(g(x), f(x, θ))² / (Var f(x, θ) + σ²)``;
4. runs one rollout of the policy with parameters x at θ.

The first ``init_points`` iterations use a scrambled Sobol design in x and θ drawn from p(θ). The policy
reported (and evaluated by :class:`~torchrl_fpo.evaluation.ExpectedReturn`, like every other method) is
the incumbent: the parameters tried so far with the highest posterior mean of g.

:class:`ALOQTrainer` is the loop: it writes the same metrics rows as :class:`~torchrl_fpo.trainer.FPOTrainer`
(``iteration``, ``env_steps``, ``eval_steps``, ``J``, ...), one iteration per rollout, and checkpoints alike.
"""

from __future__ import annotations

import json
import math
import time
import warnings

import numpy as np
import torch
from botorch.acquisition import AcquisitionFunction
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from botorch.optim import optimize_acqf
from gpytorch.mlls import ExactMarginalLogLikelihood
from torch.nn.utils import vector_to_parameters
from torch.quasirandom import SobolEngine
from tqdm.auto import tqdm

from torchrl_fpo.evaluation import ExpectedReturn, ExpectedReturnResult
from torchrl_fpo.variables import EnvVariable

__all__ = ["ALOQ", "ALOQTrainer", "MarginalExpectedImprovement", "quadrature_rule"]

_HYPER_PARTS = ("covar_module.", "mean_module.", "likelihood.")  # a SingleTaskGP's hyperparameters (not its data)


def quadrature_rule(variable: EnvVariable, n: int = 10) -> tuple[torch.Tensor, torch.Tensor]:
    """``(nodes, weights)`` with ``Σ w_j h(θ_j) ≈ E_{θ~p}[h(θ)]``: the support and its probabilities for a
    discrete θ, else n-point Gauss–Legendre on the support times p's density (weights renormalised)."""
    if variable.is_discrete:
        s = variable.support
        return s.values.to(torch.float64), s.probs.to(torch.float64)
    lo, hi = variable.support
    x, w = np.polynomial.legendre.leggauss(n)
    nodes = torch.tensor(lo + (hi - lo) * (x + 1) / 2, dtype=torch.float64)
    weights = torch.tensor(w, dtype=torch.float64) * torch.exp(variable.prior.log_prob(nodes))
    return nodes, weights / weights.sum()


def _marginal(model, X: torch.Tensor, nodes_unit: torch.Tensor, weights: torch.Tensor):
    """Posterior mean and variance of g at ``X`` (``b x d`` in the unit box): ``(b,), (b,)``."""
    b, J = X.shape[0], nodes_unit.numel()
    pts = torch.cat([X.unsqueeze(1).expand(b, J, X.shape[-1]), nodes_unit.view(1, J, 1).expand(b, J, 1)], -1)
    post = model.posterior(pts)
    mean = post.mean.squeeze(-1) @ weights
    cov = post.mvn.covariance_matrix  # b x J x J (of f, without noise)
    var = torch.einsum("j,bjk,k->b", weights, cov, weights)
    return mean, var.clamp_min(1e-12)


class MarginalExpectedImprovement(AcquisitionFunction):
    """EI of the θ-marginal g over ``best``: ``E[max(g(x) − best, 0)]`` under g's Gaussian posterior."""

    def __init__(self, model, nodes_unit: torch.Tensor, weights: torch.Tensor, best: float):
        super().__init__(model)
        self.nodes_unit, self.weights, self.best = nodes_unit, weights, float(best)

    def forward(self, X: torch.Tensor) -> torch.Tensor:  # b x 1 x d -> b
        mean, var = _marginal(self.model, X.squeeze(-2), self.nodes_unit, self.weights)
        sd = var.sqrt()
        z = (mean - self.best) / sd
        normal = torch.distributions.Normal(torch.zeros_like(z), torch.ones_like(z))
        return sd * (z * normal.cdf(z) + torch.exp(normal.log_prob(z)))


class ALOQ:
    """The ALOQ proposals over a ``dim``-parameter policy in ``[-bound, bound]^dim`` and θ.

    Args:
        variable: θ's variable (p(θ) for the marginal and the initial design).
        dim: Number of policy parameters.
        bound: Each parameter's range is ``[-bound, bound]``.
        init_points: Sobol design points before the GP is used.
        quadrature_nodes: Nodes of the quadrature over a continuous θ.
        theta_grid: Candidate θ values for step 3 (continuous θ; a discrete θ uses its support).
        num_restarts, raw_samples: The EI optimiser's starts (``botorch.optim.optimize_acqf``).
        seed: Seeds the design, θ draws and the optimiser's starts.
    """

    def __init__(
        self,
        variable: EnvVariable,
        dim: int,
        *,
        bound: float = 2.0,
        init_points: int = 20,
        quadrature_nodes: int = 10,
        theta_grid: int = 101,
        num_restarts: int = 5,
        raw_samples: int = 256,
        seed: int = 0,
    ):
        for name, v, low in (
            ("dim", dim, 1),
            ("init_points", init_points, 1),
            ("quadrature_nodes", quadrature_nodes, 2),
            ("theta_grid", theta_grid, 2),
            ("num_restarts", num_restarts, 1),
            ("raw_samples", raw_samples, 1),
        ):
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be an int >= {low}, got {v!r}")
        if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not (bound > 0 and math.isfinite(bound)):
            raise ValueError(f"bound must be a finite number > 0, got {bound!r}")
        if variable.theta_dim != 1:
            raise ValueError(
                f"ALOQ models the return over (policy parameters, θ) with a scalar θ; {variable!r} has "
                f"{variable.theta_dim} entries (its quadrature and θ choice would need a grid over each)"
            )
        self.variable, self.dim, self.bound = variable, dim, float(bound)
        self.init_points, self.num_restarts, self.raw_samples = init_points, num_restarts, raw_samples
        self.nodes, self.weights = quadrature_rule(variable, quadrature_nodes)
        if variable.is_discrete:
            self.theta_candidates = variable.support.values.to(torch.float64)
            self._theta_lo, self._theta_hi = float(self.nodes.min()), float(self.nodes.max())
        else:
            self._theta_lo, self._theta_hi = (float(v) for v in variable.support)
            self.theta_candidates = torch.linspace(self._theta_lo, self._theta_hi, theta_grid, dtype=torch.float64)
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)
        self.X = torch.zeros(0, dim, dtype=torch.float64)  # policy parameters tried
        self.theta = torch.zeros(0, dtype=torch.float64)
        self.Y = torch.zeros(0, dtype=torch.float64)  # their rollouts' returns
        self.model = None
        self.hypers: dict[str, torch.Tensor] | None = None  # the last fit's hyperparameters (its warm start)
        self.fit_failures = 0
        self.last_diag: dict[str, float] = {}

    # -- coordinates -------------------------------------------------------------------
    def _x_unit(self, x: torch.Tensor) -> torch.Tensor:
        return (x + self.bound) / (2 * self.bound)

    def _theta_unit(self, t: torch.Tensor) -> torch.Tensor:
        span = self._theta_hi - self._theta_lo
        return (t - self._theta_lo) / span if span > 0 else torch.zeros_like(t)

    # -- the GP ------------------------------------------------------------------------
    def fit(self) -> None:
        """Fits the GP's hyperparameters by maximum marginal likelihood, starting from the last fit's.

        The warm start matters for cost, not for the model: each fit optimises ~dim + 4 hyperparameters,
        and from the previous optimum L-BFGS-B needs far fewer steps than from the default initial values.
        A failed fit keeps the starting hyperparameters and is counted."""
        model = SingleTaskGP(self._train_inputs(), self.Y.unsqueeze(-1), outcome_transform=Standardize(m=1))
        if self.hypers is not None:
            model.load_state_dict(self.hypers, strict=False)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
        except Exception:  # noqa: BLE001 - keep the starting hyperparameters, count it
            self.fit_failures += 1
        model.eval()
        self.model = model
        self.hypers = {k: v.detach().clone() for k, v in model.state_dict().items() if k.startswith(_HYPER_PARTS)}

    def marginal(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """g's posterior mean and variance at parameter vectors ``x`` (``b x dim``), in return units."""
        with torch.no_grad():
            return _marginal(self.model, self._x_unit(x), self._theta_unit(self.nodes), self.weights)

    def _train_inputs(self) -> torch.Tensor:
        return torch.cat([self._x_unit(self.X), self._theta_unit(self.theta).unsqueeze(-1)], -1)

    def _condition_on_all(self) -> None:
        """The GP on every observation so far with the last fit's hyperparameters (no refit)."""
        if self.model.train_inputs[0].shape[0] == self.X.shape[0]:
            return
        model = SingleTaskGP(self._train_inputs(), self.Y.unsqueeze(-1), outcome_transform=Standardize(m=1))
        model.load_state_dict(self.hypers, strict=False)
        model.eval()
        self.model = model

    def incumbent(self) -> torch.Tensor:
        """The tried parameters with the highest posterior mean of g (the best return before any GP)."""
        if self.model is None:
            return self.X[int(torch.argmax(self.Y))].clone()
        self._condition_on_all()
        mean, _ = self.marginal(self.X)
        return self.X[int(torch.argmax(mean))].clone()

    # -- proposals ---------------------------------------------------------------------
    def propose(self) -> tuple[torch.Tensor, float]:
        """``(x, θ)`` for the next rollout."""
        n = self.X.shape[0]
        if n < self.init_points:
            sobol = SobolEngine(self.dim, scramble=True, seed=self.seed)
            x = (sobol.draw(n + 1, dtype=torch.float64)[-1] * 2 - 1) * self.bound
            theta = self.variable.sample(self.variable.true_psi, (1,), generator=self.generator).reshape(())
            self.last_diag = {"aloq_fit_s": 0.0, "aloq_acq_s": 0.0}
            return x, float(theta)
        t0 = time.perf_counter()
        self.fit()
        t1 = time.perf_counter()
        nodes_unit = self._theta_unit(self.nodes)
        best, _ = self.marginal(self.X)
        acq = MarginalExpectedImprovement(self.model, nodes_unit, self.weights, float(best.max()))
        bounds = torch.stack([torch.zeros(self.dim), torch.ones(self.dim)]).to(torch.float64)
        with torch.random.fork_rng(devices=[]):
            torch.default_generator.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=self.generator)))
            cand, _ = optimize_acqf(
                acq, bounds=bounds, q=1, num_restarts=self.num_restarts, raw_samples=self.raw_samples
            )
        x_unit = cand.reshape(-1).detach()
        theta = self._best_theta(x_unit)
        t2 = time.perf_counter()
        self.last_diag = {"aloq_fit_s": t1 - t0, "aloq_acq_s": t2 - t1}
        return x_unit * 2 * self.bound - self.bound, theta

    def _best_theta(self, x_unit: torch.Tensor) -> float:
        """θ maximising ``Cov(g(x), f(x, θ))² / (Var f(x, θ) + σ²)`` over the candidates."""
        J, C = self.nodes.numel(), self.theta_candidates.numel()
        t = torch.cat([self._theta_unit(self.nodes), self._theta_unit(self.theta_candidates)])
        pts = torch.cat([x_unit.expand(J + C, self.dim), t.unsqueeze(-1)], -1)
        with torch.no_grad():
            cov = self.model.posterior(pts).mvn.covariance_matrix  # of f, in return units (outputs un-standardised)
            # the likelihood's noise is in standardised units: Standardize's scale squared brings it to return units
            noise = self.model.likelihood.noise.reshape(-1)[0] * self.model.outcome_transform.stdvs.reshape(-1)[0] ** 2
        cross = self.weights @ cov[:J, J:]  # Cov(g, f(x, θ_c)) for each candidate
        reduction = cross**2 / (cov[J:, J:].diagonal() + noise)
        return float(self.theta_candidates[int(torch.argmax(reduction))])

    def observe(self, x: torch.Tensor, theta: float, value: float) -> None:
        self.X = torch.cat([self.X, x.reshape(1, -1).to(torch.float64)])
        self.theta = torch.cat([self.theta, torch.tensor([theta], dtype=torch.float64)])
        self.Y = torch.cat([self.Y, torch.tensor([value], dtype=torch.float64)])

    # -- state -------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "X": self.X.clone(),
            "theta": self.theta.clone(),
            "Y": self.Y.clone(),
            "generator": self.generator.get_state(),
            "fit_failures": self.fit_failures,
            "hypers": {} if self.hypers is None else {k: v.clone() for k, v in self.hypers.items()},
        }

    def load_state_dict(self, state: dict) -> None:
        keys = {"X", "theta", "Y", "generator", "fit_failures", "hypers"}
        if set(state) != keys:
            raise ValueError(f"an ALOQ state holds {sorted(keys)}, got {sorted(state)}")
        if state["X"].shape[-1] != self.dim:
            raise ValueError(f"the saved parameters have {state['X'].shape[-1]} entries, this ALOQ {self.dim}")
        self.X, self.theta, self.Y = state["X"].clone(), state["theta"].clone(), state["Y"].clone()
        self.generator.set_state(state["generator"])
        self.fit_failures = int(state["fit_failures"])
        self.hypers = {k: v.clone() for k, v in state["hypers"].items()} or None
        self.model = None


class ALOQTrainer:
    """ALOQ's loop over a policy module: one rollout per iteration, J of the incumbent by ``evaluator``.

    Args:
        actor: The policy whose trainable parameters ALOQ searches (set to the incumbent between steps).
        variable: θ's variable.
        rollouts: An :class:`ExpectedReturn` over a one-row env whose ``rollout`` runs ALOQ's episodes.
        evaluator: The :class:`ExpectedReturn` for J (as every other method's).
        iterations: The budget in rollouts.
        eval_every: Estimate J of the incumbent after every k-th rollout (and the last).
        aloq: The proposal object (defaults from ``ALOQ(variable, dim, seed=seed)``).
    """

    def __init__(
        self,
        *,
        actor,
        variable: EnvVariable,
        rollouts: ExpectedReturn,
        evaluator: ExpectedReturn,
        iterations: int,
        eval_every: int = 10,
        aloq: ALOQ | None = None,
        seed: int = 0,
        progress: bool = True,
        on_iteration=None,
        logger=None,
        label: str = "ALOQ",
    ):
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
            raise ValueError(f"iterations must be an int >= 0, got {iterations!r}")
        if isinstance(eval_every, bool) or not isinstance(eval_every, int) or eval_every < 1:
            raise ValueError(f"eval_every must be an int >= 1, got {eval_every!r}")
        self.actor, self.variable = actor, variable
        self.params = [p for p in actor.parameters() if p.requires_grad]
        dim = sum(p.numel() for p in self.params)
        self.aloq = aloq if aloq is not None else ALOQ(variable, dim, seed=seed)
        if self.aloq.dim != dim:
            raise ValueError(f"aloq searches {self.aloq.dim} parameters, the actor has {dim}")
        self.rollouts, self.evaluator = rollouts, evaluator
        self.iterations, self.eval_every, self.progress, self.label = iterations, eval_every, progress, str(label)
        self.on_iteration, self.logger = on_iteration, logger
        self._seeds = torch.Generator().manual_seed(int(seed) + 1)
        self.history: list[dict] = []
        self.evaluation: ExpectedReturnResult | None = None
        self._iteration = 0
        self._env_steps = self._eval_steps = 0
        self._node_keys: list[str] = []
        self._wall_before, self._clock = 0.0, None
        self.schedule = self  # what the recipe asks of a schedule
        self.depends_on_num_iterations = False

    @property
    def iteration(self) -> int:
        return self._iteration

    def _set(self, x: torch.Tensor) -> None:
        with torch.no_grad():
            vector_to_parameters(x.to(self.params[0].dtype), self.params)

    def _wall(self) -> float:
        return self._wall_before + (time.perf_counter() - self._clock)

    def start(self) -> None:
        if self._clock is None:
            self._clock = time.perf_counter()
        if self.evaluation is None:
            self.evaluation = self.evaluator(self.actor)
            self._eval_steps = self.evaluation.num_steps
            self._node_keys = list(self.evaluation.per_node())

    def step(self) -> dict:
        self.start()
        n = self._iteration + 1
        if n > self.iterations:
            raise RuntimeError(f"the run has finished its {self.iterations} iterations")
        x, theta = self.aloq.propose()
        self._set(x)
        seed = int(torch.randint(0, 2**31 - 1, (1,), generator=self._seeds))
        t0 = time.perf_counter()
        td = self.rollouts.rollout(self.actor, torch.tensor([[theta]], dtype=torch.float32), seed)
        ret = float(ExpectedReturn.episode_returns(td)[0])
        steps = int(td.get("mask").sum())
        t1 = time.perf_counter()
        self.aloq.observe(x, theta, ret)
        self._set(self.aloq.incumbent())
        evaluated = n % self.eval_every == 0 or n == self.iterations
        if evaluated:
            self.evaluation = self.evaluator(self.actor)
            self._eval_steps += self.evaluation.num_steps
        t2 = time.perf_counter()
        self._iteration = n
        self._env_steps += steps
        ev = self.evaluation
        nodes = ev.per_node() if evaluated else dict.fromkeys(self._node_keys, math.nan)
        row = {
            "iteration": n,
            "env_steps": self._env_steps,
            "eval_steps": self._eval_steps,
            "J": ev.value if evaluated else math.nan,
            "J_error": ev.error if evaluated else math.nan,
            **nodes,
            "aloq_theta": theta,
            "aloq_return": ret,
            "aloq_episode_steps": steps,
            "aloq_fit_failures": self.aloq.fit_failures,
            **self.aloq.last_diag,
            "collect_s": t1 - t0,
            "eval_s": t2 - t1,
            "wall_s": self._wall(),
        }
        self.history.append(row)
        self.log_row(row)
        if self.on_iteration is not None:
            self.on_iteration(row)
        return row

    def log_row(self, row: dict) -> None:
        from torchrl_fpo.trainer import log_metrics_row

        log_metrics_row(self.logger, row)

    def train(self) -> list[dict]:
        self.start()
        bar = tqdm(total=self.iterations, initial=self._iteration, disable=not self.progress, desc=self.label)
        try:
            while self._iteration < self.iterations:
                self.step()
                bar.update(1)
        finally:
            bar.close()
        return self.history

    # -- checkpointing -------------------------------------------------------------------
    def state_dict(self) -> dict:
        """The loop's state; before :meth:`start` that of a fresh loop (``{"fresh": True, "seeds": ...}``)."""
        if self.evaluation is None:
            return {"fresh": True, "seeds": self._seeds.get_state()}
        return {
            "iteration": self._iteration,
            "evaluation": self.evaluation.state_dict(),
            "env_steps": self._env_steps,
            "eval_steps": self._eval_steps,
            "node_keys": list(self._node_keys),
            "history": json.dumps(self.history),
            "seeds": self._seeds.get_state(),
            "wall_s": self._wall() if self._clock is not None else self._wall_before,
        }

    def load_state_dict(self, state: dict) -> None:
        if state.get("fresh") is True and set(state) == {"fresh", "seeds"}:  # before start()
            self._iteration, self.evaluation, self._env_steps, self._eval_steps = 0, None, 0, 0
            self._node_keys, self.history = [], []
            self._seeds.set_state(state["seeds"])
            self._wall_before, self._clock = 0.0, None
            return
        keys = {"iteration", "evaluation", "env_steps", "eval_steps", "node_keys", "history", "seeds", "wall_s"}
        if set(state) != keys:
            raise ValueError(f"an ALOQTrainer state holds {sorted(keys)}, got {sorted(state)}")
        self._iteration = int(state["iteration"])
        if self._iteration > self.iterations:
            raise ValueError(f"iterations ({self.iterations}) is below the {self._iteration} the saved run has done")
        self.evaluation = ExpectedReturnResult.from_state_dict(state["evaluation"])
        self._env_steps, self._eval_steps = int(state["env_steps"]), int(state["eval_steps"])
        self._node_keys, self.history = list(state["node_keys"]), json.loads(state["history"])
        self._seeds.set_state(state["seeds"])
        self._wall_before, self._clock = float(state["wall_s"]), None

    def checkpoint_components(self) -> dict[str, object]:
        """This loop, the ALOQ data, the actor (the incumbent), and both ExpectedReturns' seeds."""
        return {
            "trainer": self,
            "aloq": self.aloq,
            "actor": self.actor,
            "rollouts": self.rollouts,
            "evaluator": self.evaluator,
        }

    def shutdown(self) -> None:
        for ev in (self.rollouts, self.evaluator):
            ev.close()
