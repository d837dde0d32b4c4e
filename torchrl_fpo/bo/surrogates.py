"""FPO's surrogates: how :class:`~torchrl_fpo.schedules.BOSchedule` models J over ``[ψ, n/N, fingerprint]``
and scores the next ψ.

A surrogate is refitted on all observations after each one (:meth:`Surrogate.fit`, the model);
the acquisition the proposal maximises over ψ is then built on the fitted model
(:meth:`Surrogate.make_acquisition`, BoTorch's way: every acquisition takes a fitted model).
Both surrogates here use the same FPO kernel (``bo.model.fpo_kernel``). Your own is a subclass,
registered (:func:`register_surrogate`) so that a run's config names it by ``_target_`` and the
readers of a run folder find it without importing anything the folder names.

- :class:`UCBSurrogate`: the GP's hyperparameters fitted by maximum marginal likelihood
  (warm-started, optionally on a recent window), the upper confidence bound μ + κσ.
- :class:`FITBOSurrogate`: M joint posterior samples of the hyperparameters, the noise and
  FITBO's η from warm-started elliptical slice chains, and the moment-matched FITBO
  acquisition over the g-GPs they define.
"""

from __future__ import annotations

import abc
import math
from dataclasses import asdict

import torch
from botorch.acquisition import AcquisitionFunction
from botorch.models.transforms.input import Normalize
from botorch.models.transforms.outcome import Bilog

from torchrl_fpo.bo.fitbo import (
    FITBO,
    LIKELIHOODS,
    FITBOPriors,
    FITBOSampler,
    FITBOSamples,
    build_g_model,
    fpo_kernel_family,
)
from torchrl_fpo.bo.model import (
    FPOInputs,
    check_max_points,
    fit_fpo_gp,
    gp_hyperparameters,
    hyperparameter_state,
    make_fpo_gp,
    warm_start,
)
from torchrl_fpo.bo.proposal import ucb

__all__ = [
    "Surrogate",
    "UCBSurrogate",
    "FITBOSurrogate",
    "make_surrogate",
    "register_surrogate",
    "surrogate_class",
    "SURROGATES",
    "warp_outputs",
    "OUTPUT_WARPS",
]

OUTPUT_WARPS = ("none", "bilog")


def warp_outputs(Y: torch.Tensor, warp: str) -> torch.Tensor:
    """The outputs the UCB GP models: ``Y`` itself (``"none"``), or (``"bilog"``) Y centred on its median,
    scaled by its median absolute deviation (×1.4826, the normal-consistent scale; the standard deviation
    where that is 0) and passed through BoTorch's ``Bilog``, sign(z)·log(1 + |z|).

    The bilog warp is monotone, so it keeps the order of the observations and the ψ the GP's mean ranks
    first, but a catastrophic J (an update after which the policy falls at every θ: J ≈ −2750 among values
    of 300–470 on the cliff walker) lands a few units below the rest instead of dozens of standard
    deviations, and the GP need not explain it with a large noise and a short lengthscale.
    """
    if warp == "none":
        return Y
    if warp != "bilog":
        raise ValueError(f"warp must be one of {OUTPUT_WARPS}, got {warp!r}")
    med = Y.median()
    scale = 1.4826 * (Y - med).abs().median()
    if not scale > 0:
        scale = Y.std() if Y.numel() > 1 and Y.std() > 0 else torch.ones((), dtype=Y.dtype)
    return Bilog()((Y - med) / scale)[0]


class Surrogate(abc.ABC):
    """A model of J over the FPO inputs that scores candidate ψ.

    Attributes:
        name: ``"ucb"``, ``"fitbo"`` or your own (what the registry, the checkpoints and ``BOSchedule.acquisition``
            call it).
        metrics_prefix: The prefix of its fit's diagnostics in ``metrics.csv`` (``gp``: ``gp_noise``, ...;
            ``fitbo``: its samples' medians), which ``recipes/diagnose.py`` reads.
        model: The fitted model (``None`` before the first fit).
        fit_failures: How many fits fell back to the previous hyperparameters.
    """

    name: str
    metrics_prefix: str = "gp"

    def __init__(self, per_dimension: bool = False):
        if not isinstance(per_dimension, bool):
            raise ValueError(f"per_dimension must be a bool, got {per_dimension!r}")
        self.per_dimension = per_dimension
        self.model = None
        self.fit_failures = 0

    def bind(self, seed: int) -> None:
        """Called by the schedule with its seed (a surrogate without a seed of its own takes it)."""

    @abc.abstractmethod
    def fit(
        self, X: torch.Tensor, Y: torch.Tensor, layout: FPOInputs, psi_bounds: torch.Tensor, psi_names: list[str]
    ) -> dict[str, float]:
        """Refits on all observations (``X``: ``n x D``, ``Y``: ``n x 1``); returns diagnostics."""

    @abc.abstractmethod
    def make_acquisition(self, model) -> AcquisitionFunction:
        """The acquisition function over the FPO inputs on a fitted ``model`` (:attr:`model` after :meth:`fit`)."""

    def acquisition(self) -> AcquisitionFunction:
        """The acquisition function of the last fit: :meth:`make_acquisition` on :attr:`model`."""
        if self.model is None:
            raise RuntimeError(f"{type(self).__name__} has no fitted model yet: call fit() first")
        return self.make_acquisition(self.model)

    @abc.abstractmethod
    def state_dict(self) -> dict | None:
        """What the fit depends on beyond the data (``None`` before the first fit)."""

    @abc.abstractmethod
    def load_state_dict(
        self, state: dict | None, X: torch.Tensor, Y: torch.Tensor, layout: FPOInputs, psi_bounds: torch.Tensor
    ) -> None:
        """Rebuilds the fitted model from the data and :meth:`state_dict` (the same numbers as before)."""

    def reset(self) -> None:
        self.model = None


class UCBSurrogate(Surrogate):
    """The FPO GP with maximum-marginal-likelihood hyperparameters; acquisition μ + κ·σ (paper: κ = 2).

    Args:
        kappa: UCB's exploration weight.
        per_dimension: Per-dimension Hellinger kernel instead of the joint H².
        refit_every: Re-optimise the hyperparameters every k observations (1: always), otherwise keep
            them while the GP conditions on the new data.
        fit_max_points: Fit the hyperparameters on the most recent points only (``None``: all); the GP
            still conditions on every observation. Each marginal-likelihood step costs O(n³), which is
            what dominated a 1000-iteration HalfCheetah run.
        output_warp: What the GP models: J (``"none"``) or a robust monotone warp of J (``"bilog"``,
            :func:`warp_outputs`), recomputed from all observations at each fit; UCB is then taken on
            the warped scale (as are ``bo_acq_value`` and the GP's diagnostics).
    """

    name = "ucb"
    metrics_prefix = "gp"

    def __init__(
        self,
        kappa: float = 2.0,
        per_dimension: bool = False,
        refit_every: int = 1,
        fit_max_points: int | None = None,
        output_warp: str = "none",
    ):
        super().__init__(per_dimension)
        if output_warp not in OUTPUT_WARPS:
            raise ValueError(f"output_warp must be one of {OUTPUT_WARPS}, got {output_warp!r}")
        self.output_warp = output_warp
        if isinstance(kappa, bool) or not isinstance(kappa, (int, float)) or not kappa >= 0:
            raise ValueError(f"kappa must be a number >= 0, got {kappa!r}")
        if isinstance(refit_every, bool) or not isinstance(refit_every, int) or refit_every < 1:
            raise ValueError(f"refit_every must be a positive int, got {refit_every!r}")
        check_max_points("fit_max_points", fit_max_points)
        self.kappa = float(kappa)
        self.refit_every = refit_every
        self.fit_max_points = fit_max_points

    def fit(self, X, Y, layout, psi_bounds, psi_names):
        n = X.shape[0]
        model = make_fpo_gp(X, warp_outputs(Y, self.output_warp), layout, psi_bounds, self.per_dimension)
        if self.model is not None and (n - 1) % self.refit_every != 0:
            warm_start(model, self.model)
            model.eval()
            ok, refit = True, False
        else:
            model, ok = fit_fpo_gp(model, previous=self.model, max_points=self.fit_max_points)
            refit = True
        self.fit_failures += int(not ok)
        # drop the posterior caches the fit's checks built: GPyTorch builds them at the first posterior call,
        # and their last bits depend on that call, so the model is left as a function of its data and
        # hyperparameters alone (a model rebuilt from a checkpoint then predicts exactly the same numbers)
        model.train()
        model.eval()
        self.model = model
        w = self.fit_max_points
        fit_points = (n if w is None else min(n, w)) if refit else 0  # the points the hyperparameters were fit on
        return dict(
            bo_refit=float(refit),
            bo_fit_failures=float(self.fit_failures),
            bo_fit_points=float(fit_points),
            **gp_hyperparameters(model, layout, psi_names),
        )

    def make_acquisition(self, model):
        return ucb(model, self.kappa)

    def state_dict(self):
        return None if self.model is None else hyperparameter_state(self.model)

    def load_state_dict(self, state, X, Y, layout, psi_bounds):
        if state is None:
            raise ValueError("a UCBSurrogate with data needs its GP's hyperparameters (the surrogate's state)")
        model = make_fpo_gp(X, warp_outputs(Y, self.output_warp), layout, psi_bounds, self.per_dimension)
        model.load_state_dict(state, strict=False)
        model.eval()
        self.model = model

    def __repr__(self):
        return (
            f"UCBSurrogate(kappa={self.kappa}, per_dimension={self.per_dimension}, refit_every={self.refit_every}, "
            f"fit_max_points={self.fit_max_points}, output_warp={self.output_warp!r})"
        )


class FITBOSurrogate(Surrogate):
    """FITBO's fully Bayesian treatment: joint posterior samples of the kernel hyperparameters, the noise and η
    (the minimum of J's transform) on the same product kernel, ψ normalised and outputs standardised; the
    moment-matched FITBO acquisition.

    Args:
        num_samples: M, the joint posterior samples.
        burn_in: The first call's chain length (the reference code's 300).
        warm_burn_in: Later calls continue the chains for this many steps.
        max_points: The observations FITBO uses, the most recent (``None``: all): the hyperparameter
            sampling and the g-GPs of the acquisition condition on this window (its exact variance costs
            O(M·n²) per test point, which is what bounds the proposal time).
        reference_variance: The reference code's variant of the acquisition's variance.
        likelihood: The sampler's likelihood, ``"warped"`` (the default) or ``"linearised"`` (about half the
            training time; behind the warped one on the cliff walker, see ``docs/algorithm.md``).
        per_dimension: Per-dimension Hellinger kernel instead of the joint H².
        noise_prior_median, noise_prior_log_var: The log-normal prior on the noise variance of the
            standardised outputs: ``log σ_n² ~ N(log noise_prior_median, noise_prior_log_var)``. The
            defaults (1e-3, 0.1) are the FITBO reference's, made for nearly noiseless objectives.
        seed: The sampler's seed (``None``: the schedule's).
    """

    name = "fitbo"
    metrics_prefix = "fitbo"

    def __init__(
        self,
        num_samples: int = 20,
        burn_in: int = 300,
        warm_burn_in: int = 10,
        max_points: int | None = 100,
        reference_variance: bool = False,
        likelihood: str = "warped",
        per_dimension: bool = False,
        noise_prior_median: float = 1e-3,
        noise_prior_log_var: float = 0.1,
        seed: int | None = None,
    ):
        super().__init__(per_dimension)
        for name, v in (("noise_prior_median", noise_prior_median), ("noise_prior_log_var", noise_prior_log_var)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        self.noise_prior_median, self.noise_prior_log_var = float(noise_prior_median), float(noise_prior_log_var)
        for name, v, low in (
            ("num_samples", num_samples, 1),
            ("burn_in", burn_in, 1),
            ("warm_burn_in", warm_burn_in, 1),
        ):
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be an int >= {low}, got {v!r}")
        check_max_points("max_points", max_points)
        if likelihood not in LIKELIHOODS:
            raise ValueError(f"likelihood must be one of {sorted(LIKELIHOODS)}, got {likelihood!r}")
        self.num_samples, self.burn_in, self.warm_burn_in = num_samples, burn_in, warm_burn_in
        self.max_points, self.reference_variance, self.likelihood = max_points, bool(reference_variance), likelihood
        self.seed = None if seed is None else int(seed)
        self._sampler: FITBOSampler | None = None
        self._g = None  # (g-model, eta, noise)

    def bind(self, seed: int) -> None:
        if self.seed is None:
            self.seed = int(seed)

    def _new_sampler(self, layout: FPOInputs, priors: FITBOPriors | None = None) -> FITBOSampler:
        family = fpo_kernel_family(layout, self.per_dimension)
        if priors is None:
            priors = FITBOPriors(
                log_noise_mean=math.log(self.noise_prior_median), log_noise_var=self.noise_prior_log_var
            )
        return FITBOSampler(
            family,
            self.num_samples,
            burn_in=self.burn_in,
            warm_burn_in=self.warm_burn_in,
            max_points=self.max_points,
            likelihood=self.likelihood,
            seed=0 if self.seed is None else self.seed,
            priors=priors,
        )

    def _window(self, X, Y, layout, psi_bounds):
        """FITBO's window of the data, its standardised outputs and the ψ normalisation."""
        if self.max_points is not None and X.shape[0] > self.max_points:
            X, Y = X[-self.max_points :], Y[-self.max_points :]
        y = Y.squeeze(-1)
        y = (y - y.mean()) / y.std() if y.numel() > 1 and y.std() > 0 else y - y.mean()
        normalize = Normalize(layout.dim, indices=layout.psi_cols, bounds=psi_bounds.to(torch.float64))
        normalize.eval()
        return X, y, normalize

    def _build(self, X, y, normalize, samples, layout) -> None:
        family = fpo_kernel_family(layout, self.per_dimension)
        model, eta, noise = build_g_model(X, y, samples, family, input_transform=normalize)
        self.model, self._g = model, (model, eta, noise)

    def fit(self, X, Y, layout, psi_bounds, psi_names):
        if self._sampler is None:
            self._sampler = self._new_sampler(layout)
        Xw, y, normalize = self._window(X, Y, layout, psi_bounds)
        samples = self._sampler.sample(normalize(Xw), y)
        self._build(Xw, y, normalize, samples, layout)
        ls = samples.log_lengthscales.exp().median(0).values
        p = layout.psi_dim
        names = [f"fitbo_ls_{n}" for n in psi_names] + ["fitbo_ls_iteration"]
        names += (
            ["fitbo_ls_fingerprint"]
            if ls.numel() == p + 2
            else [f"fitbo_ls_fingerprint_{i}" for i in range(ls.numel() - p - 1)]
        )
        diag = {n: float(v) for n, v in zip(names, ls)}
        diag.update(
            fitbo_outputscale=float(samples.log_outputscale.exp().median()),
            fitbo_noise=float(samples.log_noise.exp().median()),
            fitbo_xi=float(samples.log_xi.exp().median()),
        )
        return diag

    def make_acquisition(self, model):
        _, eta, noise = self._g  # the g-GPs' η and noise, of the same fit as the model
        return FITBO(model, eta, noise, reference_variance=self.reference_variance)

    def state_dict(self):
        s = self._sampler
        if s is None:
            return None
        return {
            "chains": None if s.state is None else s.state.clone(),
            "priors": asdict(s.priors),
            "generator": s.generator.get_state(),
            "calls": s.calls,
        }

    def load_state_dict(self, state, X, Y, layout, psi_bounds):
        if state is None:
            raise ValueError("a FITBOSurrogate with data needs its chains (the surrogate's state)")
        self._sampler = self._new_sampler(layout, FITBOPriors(**{k: float(v) for k, v in state["priors"].items()}))
        self._sampler.state = None if state["chains"] is None else state["chains"].to(torch.float64).clone()
        self._sampler.generator.set_state(state["generator"])
        self._sampler.calls = int(state["calls"])
        Xw, y, normalize = self._window(X, Y, layout, psi_bounds)
        self._build(Xw, y, normalize, FITBOSamples.from_flat(self._sampler.state), layout)

    def reset(self) -> None:
        super().reset()
        self._sampler, self._g = None, None

    def __repr__(self):
        return (
            f"FITBOSurrogate(num_samples={self.num_samples}, burn_in={self.burn_in}, "
            f"warm_burn_in={self.warm_burn_in}, max_points={self.max_points}, likelihood={self.likelihood!r}, "
            f"reference_variance={self.reference_variance}, per_dimension={self.per_dimension}, "
            f"noise_prior_median={self.noise_prior_median}, noise_prior_log_var={self.noise_prior_log_var})"
        )


#: The registered surrogates, by name and by ``_target_`` (``module.Class``): see :func:`register_surrogate`.
SURROGATES: dict[str, type[Surrogate]] = {}


def _target(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def register_surrogate(cls: type[Surrogate], *, replace: bool = False) -> type[Surrogate]:
    """Adds a :class:`Surrogate` subclass to :data:`SURROGATES` under its ``name`` and its ``_target_``; returns it
    (usable as a class decorator). A run names its surrogate in ``method.schedule.surrogate._target_``; a reader
    of the run folder (``recipes/diagnose.py``) finds the class here, from the modules you import
    (``--imports``), never by importing what the folder names.

    Raises:
        ValueError: ``cls`` is not a Surrogate subclass with a ``name``, or the name is taken by another class
            and ``replace`` is false.
    """
    if not (isinstance(cls, type) and issubclass(cls, Surrogate)):
        raise ValueError(f"cls must be a subclass of Surrogate, got {cls!r}")
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"{cls.__name__}.name must be an identifier (what the registry calls it), got {name!r}")
    for key in (name, _target(cls)):
        if key in SURROGATES and SURROGATES[key] is not cls and not replace:
            raise ValueError(
                f"a surrogate {key!r} is registered already ({SURROGATES[key].__name__}); pass "
                "replace=True to replace it"
            )
    SURROGATES[name] = SURROGATES[_target(cls)] = cls
    return cls


def surrogate_class(name_or_target: str) -> type[Surrogate]:
    """The registered surrogate of a name (``"ucb"``) or a ``_target_`` (``"torchrl_fpo.bo.surrogates.UCBSurrogate"``).

    Raises:
        ValueError: naming the registered ones, if it is not registered (import the module that registers it).
    """
    if name_or_target not in SURROGATES:
        names = sorted(k for k in SURROGATES if "." not in k)
        raise ValueError(
            f"no surrogate {name_or_target!r} is registered (registered: {names}); import the module "
            "that calls register_surrogate for it first"
        )
    return SURROGATES[name_or_target]


register_surrogate(UCBSurrogate)
register_surrogate(FITBOSurrogate)


def make_surrogate(surrogate) -> Surrogate:
    """A :class:`Surrogate` from an instance (returned as is) or a registered name (``"ucb"``, ``"fitbo"``, or one
    of yours: its defaults)."""
    if isinstance(surrogate, Surrogate):
        return surrogate
    if isinstance(surrogate, str) and surrogate in SURROGATES:
        return SURROGATES[surrogate]()
    raise ValueError(
        f"surrogate must be a Surrogate (UCBSurrogate, FITBOSurrogate, or your own) or one of "
        f"{sorted(k for k in SURROGATES if '.' not in k)}, got {surrogate!r}"
    )
