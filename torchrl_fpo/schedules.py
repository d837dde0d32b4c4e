"""ψ schedules: how each method picks the sampling distribution q_ψ for the next batch.

A schedule has two methods, called by the trainer once per iteration:
``propose(context) -> psi`` before collecting the batch, and
``observe(psi, context, value)`` once J of the resulting policy is known.
``context`` describes the policy the batch is collected with (its iteration
index and its J-estimation rollouts, from which a BO schedule computes a
fingerprint). Naive, Fixed and Random ignore the context.

A schedule whose ``needs_evaluation`` is True (BO) must see J after every
update; the others let the trainer estimate J only every ``eval_every``
iterations (their ``observe`` is then called only after an estimate).
"""

from __future__ import annotations

import abc
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import torch

from botorch.models.transforms.input import Normalize

from torchrl_fpo.bo.fitbo import (
    FITBO, LIKELIHOODS, FITBOPriors, FITBOSamples, FITBOSampler, build_g_model, fpo_kernel_family,
)
from torchrl_fpo.bo.model import (
    FPOInputs, check_max_points, fit_fpo_gp, gp_hyperparameters, hyperparameter_state, make_fpo_gp, warm_start,
)
from torchrl_fpo.bo.proposal import maximize_over_psi, ucb
from torchrl_fpo.evaluation import ExpectedReturnResult
from torchrl_fpo.fingerprints import action_fingerprint, state_fingerprint
from torchrl_fpo.variables import EnvVariable

__all__ = ["ScheduleContext", "PsiSchedule", "NaiveSchedule", "FixedSchedule", "RandomSchedule", "BOSchedule"]


@dataclass
class ScheduleContext:
    """The state of training when ψ is chosen for iteration ``iteration + 1``.

    Attributes:
        iteration: n, the index of the current policy π_n (0 before any update).
        num_iterations: N, the run's total number of iterations.
        evaluation: The J estimate of π_n (its rollouts give the fingerprint).
        extras: Anything else a custom trainer wants to pass along.
    """

    iteration: int
    num_iterations: int
    evaluation: ExpectedReturnResult | None = None
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def progress(self) -> float:
        """n / N, the GP's iteration input."""
        return self.iteration / max(self.num_iterations, 1)


class PsiSchedule(abc.ABC):
    """The ψ-strategy interface (see the module docstring)."""

    needs_evaluation: bool = False  # True: observe() needs J after every update (the trainer's eval_every = 1)
    depends_on_num_iterations: bool = False  # True: proposals read n/N (a run extended to a larger N differs)

    def __init__(self, variable: EnvVariable):
        if not isinstance(variable, EnvVariable):
            raise ValueError(f"variable must be an EnvVariable, got {type(variable).__name__}")
        self.variable = variable

    @abc.abstractmethod
    def propose(self, context: ScheduleContext) -> torch.Tensor:
        """ψ for the next batch (a ``psi_dim`` float64 tensor inside the bounds)."""

    def observe(self, psi: torch.Tensor, context: ScheduleContext, value: float) -> None:
        """Records that a batch drawn with ``psi`` from the policy of ``context`` led to J = ``value``."""

    def diagnostics(self) -> dict[str, float]:
        """Extra per-iteration numbers for the metrics file (e.g. GP hyperparameters)."""
        return {}

    def state_dict(self) -> dict:
        """Everything the next proposals depend on beyond the constructor's arguments (none here)."""
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Restores a :meth:`state_dict` (built by a schedule constructed with the same arguments)."""
        if state:
            raise ValueError(f"{type(self).__name__} has no state, got keys {sorted(state)}")


class NaiveSchedule(PsiSchedule):
    """θ ~ p(θ): ψ is the true parameter every iteration."""

    def propose(self, context):
        return self.variable.true_psi


class FixedSchedule(PsiSchedule):
    """ψ = ``psi`` every iteration (the paper's Fixed(x) baselines on Ant)."""

    def __init__(self, variable: EnvVariable, psi):
        super().__init__(variable)
        self.psi = variable.validate_psi(psi, "psi")

    def propose(self, context):
        return self.psi.clone()


class RandomSchedule(PsiSchedule):
    """ψ ~ Uniform(ψ domain), redrawn every iteration from a seeded generator
    (:meth:`~torchrl_fpo.variables.EnvVariable.sample_psi_uniform`: for a discrete θ
    with more than two values a flat Dirichlet draw on the simplex).
    """

    def __init__(self, variable: EnvVariable, seed: int = 0):
        super().__init__(variable)
        self.generator = torch.Generator().manual_seed(int(seed))

    def propose(self, context):
        return self.variable.sample_psi_uniform(self.generator)

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        if set(state) != {"generator"}:
            raise ValueError(f"a RandomSchedule state holds 'generator', got keys {sorted(state)}")
        self.generator.set_state(state["generator"])


class BOSchedule(PsiSchedule):
    """FPO: ψ by Bayesian optimisation, conditioned on the policy's fingerprint.

    The data are ``x = [ψ_{n-1}, (n-1)/N, fgp(π_{n-1})] → J(π_n)``. Each
    :meth:`observe` adds one point and refits the GP (warm-started; the
    hyperparameters are re-optimised every ``refit_every`` observations and
    otherwise kept while the GP conditions on the new data). :meth:`propose`
    maximises the acquisition over ψ with ``[n/N, fgp(π_n)]`` fixed; with no
    data yet it returns a seeded uniform draw from the ψ domain (ψ_0).

    With ``acquisition="fitbo"`` the GP is FITBO's: each observe draws
    ``fitbo_samples`` joint posterior samples of the kernel hyperparameters, the
    noise and η (warm-started elliptical slice chains on the same product kernel,
    ψ normalised, outputs standardised) and proposes by the moment-matched FITBO
    acquisition.

    Args:
        variable: The environment variable (its ψ domain must be a box).
        acquisition: ``"ucb"`` (κ = ``kappa``) or ``"fitbo"``.
        fingerprint: ``"state"`` (FPO(S)) or ``"action"`` (FPO(A)).
        kappa: UCB's exploration weight (paper: 2).
        per_dimension: Per-dimension Hellinger kernel instead of the joint H².
        refit_every: Re-optimise hyperparameters every k observations (1: always).
        ucb_fit_max_points: Fit UCB's hyperparameters on the most recent points only
            (``None``: all); the GP still conditions on every observation. Each
            marginal-likelihood step costs O(n³) (and the kernel O(n²·d)), which
            is what dominated a 1000-iteration HalfCheetah run (``fit_fpo_gp``).
        num_restarts, raw_samples, maxiter: The acquisition optimiser's budget.
        seed: Seeds ψ_0 and the acquisition optimiser.
        obs_key, action_key: Rollout entries fingerprinted.
        fitbo_samples, fitbo_burn_in, fitbo_warm_burn_in: FITBO's M and chain lengths.
        fitbo_max_points: Observations FITBO uses, the most recent (``None``: all): both the
            hyperparameter sampling and the g-GPs of the acquisition condition on this window.
        fitbo_reference_variance: FITBO with the reference code's variant of v.
        fitbo_likelihood: The sampler's likelihood, ``"linearised"`` or ``"warped"``.
    """

    needs_evaluation = True
    depends_on_num_iterations = True  # the GP's iteration input is n/N

    def __init__(self, variable: EnvVariable, acquisition: str = "ucb", fingerprint: str = "state", *,
                 kappa: float = 2.0, per_dimension: bool = False, refit_every: int = 1,
                 ucb_fit_max_points: int | None = None, num_restarts: int = 8,
                 raw_samples: int = 256, maxiter: int = 200, seed: int = 0, obs_key: str = "observation",
                 action_key: str = "action", fitbo_samples: int = 20, fitbo_burn_in: int = 300,
                 fitbo_warm_burn_in: int = 10, fitbo_max_points: int | None = 100,
                 fitbo_reference_variance: bool = False, fitbo_likelihood: str = "linearised"):
        super().__init__(variable)
        if acquisition not in ("ucb", "fitbo"):
            raise ValueError(f"acquisition must be 'ucb' or 'fitbo', got {acquisition!r}")
        if fingerprint not in ("state", "action"):
            raise ValueError(f"fingerprint must be 'state' or 'action', got {fingerprint!r}")
        if not kappa >= 0:
            raise ValueError(f"kappa must be >= 0, got {kappa}")
        if not isinstance(refit_every, int) or refit_every < 1:
            raise ValueError(f"refit_every must be a positive int, got {refit_every!r}")
        check_max_points("ucb_fit_max_points", ucb_fit_max_points)
        check_max_points("fitbo_max_points", fitbo_max_points)
        if not variable.psi_is_box:
            raise ValueError("BOSchedule needs a box ψ domain (a BetaVariable, a two-valued DiscreteVariable, or a "
                             f"ProductVariable of them); {variable!r} has a ψ on a simplex")
        self.acquisition = acquisition
        self.fingerprint = fingerprint
        self.kappa = float(kappa)
        self.per_dimension = per_dimension
        self.refit_every = refit_every
        self.ucb_fit_max_points = ucb_fit_max_points
        self.num_restarts, self.raw_samples, self.maxiter = num_restarts, raw_samples, maxiter
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)
        self.obs_key, self.action_key = obs_key, action_key
        self.X: list[torch.Tensor] = []
        self.Y: list[float] = []
        self.model = None
        self.layout = None
        self.fitbo_samples, self.fitbo_burn_in = fitbo_samples, fitbo_burn_in
        self.fitbo_warm_burn_in, self.fitbo_reference_variance = fitbo_warm_burn_in, fitbo_reference_variance
        self.fitbo_max_points = fitbo_max_points
        if fitbo_likelihood not in LIKELIHOODS:
            raise ValueError(f"fitbo_likelihood must be one of {sorted(LIKELIHOODS)}, got {fitbo_likelihood!r}")
        self.fitbo_likelihood = fitbo_likelihood
        self._sampler: FITBOSampler | None = None
        self._fitbo = None  # (g-model, eta, noise)
        self._fgp_cache: tuple[object, torch.Tensor] | None = None  # (the evaluation it came from, fingerprint)
        self._diag: dict[str, float] = {}
        self._fit_failures = 0

    # -- helpers ---------------------------------------------------------------------
    def fingerprint_of(self, context: ScheduleContext) -> torch.Tensor:
        """The fingerprint of the policy of ``context`` (cached per context)."""
        if context.evaluation is None:
            raise ValueError("BOSchedule needs context.evaluation (the J-rollouts) to fingerprint the policy")
        if self._fgp_cache is not None and self._fgp_cache[0] is context.evaluation:
            return self._fgp_cache[1]  # held by reference: an id() could be reused once the old one is freed
        rollouts = context.evaluation.rollouts
        fgp = (state_fingerprint(rollouts, self.obs_key) if self.fingerprint == "state"
               else action_fingerprint(rollouts, self.action_key))
        self._fgp_cache = (context.evaluation, fgp)
        return fgp

    def _context_vector(self, context: ScheduleContext) -> torch.Tensor:
        fgp = self.fingerprint_of(context)
        return torch.cat([torch.tensor([context.progress], dtype=torch.float64), fgp])

    # -- the schedule interface ------------------------------------------------------------
    def propose(self, context: ScheduleContext) -> torch.Tensor:
        ctx = self._context_vector(context)
        if self.model is None:
            self._diag.update(bo_acq_s=0.0, bo_acq_value=float("nan"))
            return self.variable.sample_psi_uniform(self.generator)
        t = time.perf_counter()
        acq = ucb(self.model, self.kappa) if self.acquisition == "ucb" else \
            FITBO(*self._fitbo, reference_variance=self.fitbo_reference_variance)
        seed = int(torch.randint(0, 2**31 - 1, (1,), generator=self.generator))
        psi, value = maximize_over_psi(acq, self.layout, self.variable.psi_bounds, ctx,
                                       num_restarts=self.num_restarts, raw_samples=self.raw_samples, seed=seed,
                                       maxiter=self.maxiter)
        self._diag.update(bo_acq_s=time.perf_counter() - t, bo_acq_value=value)
        return psi

    def observe(self, psi: torch.Tensor, context: ScheduleContext, value: float) -> None:
        if not math.isfinite(value):
            raise ValueError(f"value must be finite, got {value}")
        psi = self.variable.validate_psi(psi)
        x = torch.cat([psi, self._context_vector(context)])
        if self.layout is None:
            self.layout = FPOInputs(self.variable.psi_dim, (x.numel() - self.variable.psi_dim - 1) // 2)
        self.X.append(x)
        self.Y.append(float(value))
        t = time.perf_counter()
        X = torch.stack(self.X)
        Y = torch.tensor(self.Y, dtype=torch.float64).unsqueeze(-1)
        if self.acquisition == "ucb":
            self._fit_ucb(X, Y)
        else:
            self._fit_fitbo(X, Y)
        self._diag.update(bo_fit_s=time.perf_counter() - t, bo_points=float(len(self.Y)))

    def _fit_ucb(self, X: torch.Tensor, Y: torch.Tensor) -> None:
        model = make_fpo_gp(X, Y, self.layout, self.variable.psi_bounds, self.per_dimension)
        if self.model is not None and (len(self.Y) - 1) % self.refit_every != 0:
            warm_start(model, self.model)
            model.eval()
            ok, refit = True, False
        else:
            model, ok = fit_fpo_gp(model, previous=self.model, max_points=self.ucb_fit_max_points)
            refit = True
        self._fit_failures += int(not ok)
        # drop the posterior caches the fit's checks built: GPyTorch builds them at the first posterior call,
        # and their last bits depend on that call, so the model is left as a function of its data and
        # hyperparameters alone (a model rebuilt from a checkpoint then predicts exactly the same numbers)
        model.train()
        model.eval()
        self.model = model
        n, w = len(self.Y), self.ucb_fit_max_points
        fit_points = (n if w is None else min(n, w)) if refit else 0  # the points the hyperparameters were fit on
        self._diag.update(bo_refit=float(refit), bo_fit_failures=float(self._fit_failures), bo_fit_points=float(fit_points),
                          **gp_hyperparameters(model, self.layout, self.variable.psi_names))

    def _fit_fitbo(self, X: torch.Tensor, Y: torch.Tensor) -> None:
        family = fpo_kernel_family(self.layout, self.per_dimension)
        if self._sampler is None:
            self._sampler = FITBOSampler(family, self.fitbo_samples, burn_in=self.fitbo_burn_in,
                                         warm_burn_in=self.fitbo_warm_burn_in, max_points=self.fitbo_max_points,
                                         likelihood=self.fitbo_likelihood, seed=self.seed)
        X, y, normalize = self._fitbo_data(X, Y)
        samples = self._sampler.sample(normalize(X), y)
        self._build_fitbo(X, y, normalize, samples)
        ls = samples.log_lengthscales.exp().median(0).values
        p = self.layout.psi_dim
        names = [f"fitbo_ls_{n}" for n in self.variable.psi_names] + ["fitbo_ls_iteration"]
        names += ["fitbo_ls_fingerprint"] if ls.numel() == p + 2 else \
            [f"fitbo_ls_fingerprint_{i}" for i in range(ls.numel() - p - 1)]
        self._diag.update({n: float(v) for n, v in zip(names, ls)})
        self._diag.update(fitbo_outputscale=float(samples.log_outputscale.exp().median()),
                          fitbo_noise=float(samples.log_noise.exp().median()),
                          fitbo_xi=float(samples.log_xi.exp().median()))

    def _fitbo_data(self, X: torch.Tensor, Y: torch.Tensor):
        """FITBO's window of the data, its standardised outputs and the ψ normalisation."""
        if self.fitbo_max_points is not None and X.shape[0] > self.fitbo_max_points:
            # the most recent window, for the hyperparameters and the g-GPs alike: the acquisition's exact
            # variance costs O(M·n²) per test point, so this is what bounds the proposal time
            X, Y = X[-self.fitbo_max_points :], Y[-self.fitbo_max_points :]
        y = Y.squeeze(-1)
        y = (y - y.mean()) / y.std() if y.numel() > 1 and y.std() > 0 else y - y.mean()
        normalize = Normalize(self.layout.dim, indices=self.layout.psi_cols,
                              bounds=self.variable.psi_bounds.to(torch.float64))
        normalize.eval()
        return X, y, normalize

    def _build_fitbo(self, X, y, normalize, samples) -> None:
        family = fpo_kernel_family(self.layout, self.per_dimension)
        model, eta, noise = build_g_model(X, y, samples, family, input_transform=normalize)
        self.model, self._fitbo = model, (model, eta, noise)

    def diagnostics(self) -> dict[str, float]:
        return dict(self._diag)

    # -- checkpointing -------------------------------------------------------------------
    def state_dict(self) -> dict:
        """The data, the generator, the GP's hyperparameters (UCB) or FITBO's chains, priors and generator.

        Everything derived from these (the GP's posterior, the outcome
        standardisation, FITBO's g-GPs, the fingerprint of the current context)
        is rebuilt by :meth:`load_state_dict`, the same numbers as before.
        """
        state = {
            "X": torch.stack(self.X) if self.X else torch.zeros(0, dtype=torch.float64),
            "Y": torch.tensor(self.Y, dtype=torch.float64),
            "layout": None if self.layout is None else [self.layout.psi_dim, self.layout.fingerprint_dim],
            "generator": self.generator.get_state(),
            "fit_failures": self._fit_failures,
            "diag": dict(self._diag),
            "gp": None,
            "fitbo": None,
        }
        if self.acquisition == "ucb" and self.model is not None:
            state["gp"] = hyperparameter_state(self.model)
        if self._sampler is not None:
            s = self._sampler
            state["fitbo"] = {"chains": None if s.state is None else s.state.clone(), "priors": asdict(s.priors),
                              "generator": s.generator.get_state(), "calls": s.calls}
        return state

    def load_state_dict(self, state: dict) -> None:
        keys = {"X", "Y", "layout", "generator", "fit_failures", "diag", "gp", "fitbo"}
        if set(state) != keys:
            raise ValueError(f"a BOSchedule state holds {sorted(keys)}, got keys {sorted(state)}")
        if (state["gp"] is not None) != (self.acquisition == "ucb" and len(state["Y"]) > 0) or \
                (state["fitbo"] is not None and self.acquisition != "fitbo"):
            raise ValueError(f"the state is not of a BOSchedule with acquisition={self.acquisition!r}")
        self.X = list(state["X"].to(torch.float64).unbind(0)) if len(state["Y"]) else []
        self.Y = [float(v) for v in state["Y"]]
        self.layout = None if state["layout"] is None else FPOInputs(*[int(v) for v in state["layout"]])
        self.generator.set_state(state["generator"])
        self._fit_failures = int(state["fit_failures"])
        self._diag = {k: float(v) for k, v in state["diag"].items()}
        self._fgp_cache = None
        self.model, self._fitbo, self._sampler = None, None, None
        if not self.Y:
            return
        X = torch.stack(self.X)
        Y = torch.tensor(self.Y, dtype=torch.float64).unsqueeze(-1)
        if self.acquisition == "ucb":
            model = make_fpo_gp(X, Y, self.layout, self.variable.psi_bounds, self.per_dimension)
            model.load_state_dict(state["gp"], strict=False)
            model.eval()
            self.model = model
            return
        f = state["fitbo"]
        family = fpo_kernel_family(self.layout, self.per_dimension)
        self._sampler = FITBOSampler(family, self.fitbo_samples, burn_in=self.fitbo_burn_in,
                                     warm_burn_in=self.fitbo_warm_burn_in, max_points=self.fitbo_max_points,
                                     likelihood=self.fitbo_likelihood, seed=self.seed,
                                     priors=FITBOPriors(**{k: float(v) for k, v in f["priors"].items()}))
        self._sampler.state = None if f["chains"] is None else f["chains"].to(torch.float64).clone()
        self._sampler.generator.set_state(f["generator"])
        self._sampler.calls = int(f["calls"])
        Xw, y, normalize = self._fitbo_data(X, Y)
        self._build_fitbo(Xw, y, normalize, FITBOSamples.from_flat(self._sampler.state))
