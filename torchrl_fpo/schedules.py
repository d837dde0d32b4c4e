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
import copy
import math
import time
from dataclasses import dataclass, field
from typing import Any

import torch

from torchrl_fpo.bo.model import FPOInputs
from torchrl_fpo.bo.proposal import PSI_SEARCHES, search_psi
from torchrl_fpo.bo.surrogates import Surrogate, make_surrogate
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
    :meth:`observe` adds one point and refits the surrogate on all of them;
    :meth:`propose` maximises the surrogate's acquisition over ψ with
    ``[n/N, fgp(π_n)]`` fixed; with no data yet it returns a seeded uniform draw
    from the ψ domain (ψ_0).

    Args:
        variable: The environment variable (its ψ domain must be a box).
        surrogate: A :class:`~torchrl_fpo.bo.surrogates.Surrogate`: ``UCBSurrogate(kappa=2)``
            (FPO-UCB) or ``FITBOSurrogate()`` (FPO-FITBO), or the name ``"ucb"`` / ``"fitbo"``
            for one with its defaults.
        fingerprint: ``"state"`` (FPO(S)) or ``"action"`` (FPO(A)).
        num_restarts, raw_samples, maxiter: The acquisition optimiser's budget.
        psi_search: How ψ is searched: ``"multistart"`` (BoTorch's multi-start L-BFGS-B from
            ``raw_samples`` raw points, ``num_restarts`` starts), ``"grid"`` (one-dimensional ψ: α on
            ``raw_samples`` evenly spaced ψ, refined by L-BFGS-B from the best) or ``"auto"`` (the grid
            where ψ is one-dimensional, multi-start otherwise).
        seed: Seeds ψ_0, the acquisition optimiser and a surrogate without a seed of its own.
        obs_key, action_key: Rollout entries fingerprinted.

    Example::

        BOSchedule(variable, UCBSurrogate(kappa=2.0, fit_max_points=200), fingerprint="state")   # FPO-UCB(S)
        BOSchedule(variable, FITBOSurrogate(), fingerprint="action")                            # FPO-FITBO(A)
        BOSchedule(variable, FITBOSurrogate(likelihood="linearised"), fingerprint="action")     # FITBO's own likelihood
    """

    needs_evaluation = True
    depends_on_num_iterations = True  # the GP's iteration input is n/N

    def __init__(
        self,
        variable: EnvVariable,
        surrogate: Surrogate | str = "ucb",
        fingerprint: str = "state",
        *,
        num_restarts: int = 8,
        raw_samples: int = 256,
        maxiter: int = 200,
        seed: int = 0,
        psi_search: str = "multistart",
        obs_key: str = "observation",
        action_key: str = "action",
    ):
        super().__init__(variable)
        # the schedule's own copy: one surrogate object given to several schedules must not be shared by them
        self.surrogate = copy.deepcopy(make_surrogate(surrogate))
        if fingerprint not in ("state", "action"):
            raise ValueError(f"fingerprint must be 'state' or 'action', got {fingerprint!r}")
        for name, v in (("num_restarts", num_restarts), ("raw_samples", raw_samples), ("maxiter", maxiter)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        if not variable.psi_is_box:
            raise ValueError(
                "BOSchedule needs a box ψ domain (a BetaVariable, a two-valued DiscreteVariable, or a "
                f"ProductVariable of them); {variable!r} has a ψ on a simplex"
            )
        if psi_search not in PSI_SEARCHES:
            raise ValueError(f"psi_search must be one of {PSI_SEARCHES}, got {psi_search!r}")
        if psi_search == "grid" and variable.psi_dim != 1:
            raise ValueError(
                f"psi_search='grid' needs a one-dimensional psi, {variable!r} has psi_dim="
                f"{variable.psi_dim} (use 'multistart' or 'auto')"
            )
        if psi_search != "multistart" and raw_samples < 2:
            raise ValueError(
                f"raw_samples (the grid's points) must be >= 2 for psi_search={psi_search!r}, got {raw_samples}"
            )
        self.fingerprint = fingerprint
        self.psi_search = psi_search
        self.num_restarts, self.raw_samples, self.maxiter = num_restarts, raw_samples, maxiter
        self.seed = int(seed)
        self.surrogate.bind(self.seed)
        self.generator = torch.Generator().manual_seed(self.seed)
        self.obs_key, self.action_key = obs_key, action_key
        self.X: list[torch.Tensor] = []
        self.Y: list[float] = []
        self.layout = None
        self._fgp_cache: tuple[object, torch.Tensor] | None = None  # (the evaluation it came from, fingerprint)
        self._diag: dict[str, float] = {}

    @property
    def acquisition(self) -> str:
        """The surrogate's name: ``"ucb"`` or ``"fitbo"``."""
        return self.surrogate.name

    @property
    def model(self):
        """The surrogate's fitted GP (``None`` before the first observation)."""
        return self.surrogate.model

    # -- helpers ---------------------------------------------------------------------
    def fingerprint_of(self, context: ScheduleContext) -> torch.Tensor:
        """The fingerprint of the policy of ``context`` (cached per context)."""
        if context.evaluation is None:
            raise ValueError("BOSchedule needs context.evaluation (the J-rollouts) to fingerprint the policy")
        if self._fgp_cache is not None and self._fgp_cache[0] is context.evaluation:
            return self._fgp_cache[1]  # held by reference: an id() could be reused once the old one is freed
        rollouts = context.evaluation.rollouts
        fgp = (
            state_fingerprint(rollouts, self.obs_key)
            if self.fingerprint == "state"
            else action_fingerprint(rollouts, self.action_key)
        )
        self._fgp_cache = (context.evaluation, fgp)
        return fgp

    def _context_vector(self, context: ScheduleContext) -> torch.Tensor:
        fgp = self.fingerprint_of(context)
        return torch.cat([torch.tensor([context.progress], dtype=torch.float64), fgp])

    def _data(self) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.stack(self.X), torch.tensor(self.Y, dtype=torch.float64).unsqueeze(-1)

    # -- the schedule interface ------------------------------------------------------------
    def propose(self, context: ScheduleContext) -> torch.Tensor:
        ctx = self._context_vector(context)
        if self.model is None:
            self._diag.update(bo_acq_s=0.0, bo_acq_value=float("nan"))
            return self.variable.sample_psi_uniform(self.generator)
        t = time.perf_counter()
        seed = int(torch.randint(0, 2**31 - 1, (1,), generator=self.generator))
        psi, value = search_psi(
            self.psi_search,
            self.surrogate.acquisition(),
            self.layout,
            self.variable.psi_bounds,
            ctx,
            num_restarts=self.num_restarts,
            raw_samples=self.raw_samples,
            seed=seed,
            maxiter=self.maxiter,
        )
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
        X, Y = self._data()
        self._diag.update(self.surrogate.fit(X, Y, self.layout, self.variable.psi_bounds, self.variable.psi_names))
        self._diag.update(bo_fit_s=time.perf_counter() - t, bo_points=float(len(self.Y)))

    def diagnostics(self) -> dict[str, float]:
        return dict(self._diag)

    # -- checkpointing -------------------------------------------------------------------
    def state_dict(self) -> dict:
        """The data, the generator and the surrogate's state under ``"surrogate"``, tagged by its name
        (``{"name": "ucb", "state": <the GP's hyperparameters>}``; FITBO: its chains, priors and generator; any
        registered surrogate: its own :meth:`~torchrl_fpo.bo.surrogates.Surrogate.state_dict`).

        Everything derived from these (the GP's posterior, the outcome
        standardisation, FITBO's g-GPs, the fingerprint of the current context)
        is rebuilt by :meth:`load_state_dict`, the same numbers as before.
        """
        return {
            "X": torch.stack(self.X) if self.X else torch.zeros(0, dtype=torch.float64),
            "Y": torch.tensor(self.Y, dtype=torch.float64),
            "layout": None if self.layout is None else [self.layout.psi_dim, self.layout.fingerprint_dim],
            "generator": self.generator.get_state(),
            "fit_failures": self.surrogate.fit_failures,
            "diag": dict(self._diag),
            "surrogate": {"name": self.surrogate.name, "state": self.surrogate.state_dict()},
        }

    @staticmethod
    def _upgrade_state(state: dict) -> dict:
        """A state written before the surrogate's was tagged (its keys ``"gp"`` and ``"fitbo"``, one of them
        ``None``) in today's layout."""
        if "surrogate" in state or not {"gp", "fitbo"} <= set(state):
            return state
        state = dict(state)
        gp, fitbo = state.pop("gp"), state.pop("fitbo")
        if gp is not None and fitbo is not None:
            raise ValueError("a BOSchedule state holds both a 'gp' and a 'fitbo' state: not one schedule's")
        name = "fitbo" if fitbo is not None else "ucb" if gp is not None else None
        state["surrogate"] = {"name": name, "state": fitbo if fitbo is not None else gp}
        return state

    def load_state_dict(self, state: dict) -> None:
        state = self._upgrade_state(state)
        keys = {"X", "Y", "layout", "generator", "fit_failures", "diag", "surrogate"}
        if set(state) != keys:
            raise ValueError(f"a BOSchedule state holds {sorted(keys)}, got keys {sorted(state)}")
        tagged = state["surrogate"]
        if not isinstance(tagged, dict) or set(tagged) != {"name", "state"}:
            raise ValueError(f"a BOSchedule state's 'surrogate' is {{'name': ..., 'state': ...}}, got {tagged!r}")
        has_data = len(state["Y"]) > 0
        if (tagged["state"] is None) == has_data or (has_data and tagged["name"] != self.surrogate.name):
            raise ValueError(
                f"the state is not of a BOSchedule with acquisition={self.acquisition!r} "
                f"(its surrogate {self.surrogate!r}; the state's: {tagged['name']!r})"
            )
        self.X = list(state["X"].to(torch.float64).unbind(0)) if has_data else []
        self.Y = [float(v) for v in state["Y"]]
        self.layout = None if state["layout"] is None else FPOInputs(*[int(v) for v in state["layout"]])
        self.generator.set_state(state["generator"])
        self.surrogate.fit_failures = int(state["fit_failures"])
        self._diag = {k: float(v) for k, v in state["diag"].items()}
        self._fgp_cache = None
        self.surrogate.reset()
        if not self.Y:
            return
        X, Y = self._data()
        self.surrogate.load_state_dict(tagged["state"], X, Y, self.layout, self.variable.psi_bounds)

    def __repr__(self) -> str:
        return f"BOSchedule({self.surrogate!r}, fingerprint={self.fingerprint!r}, points={len(self.Y)})"
