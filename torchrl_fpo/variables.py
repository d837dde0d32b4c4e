"""Environment variables θ: their true distribution p(θ) and the family q_ψ.

An :class:`EnvVariable` is everything the rest of the library needs to know
about θ: the prior p(θ), the proposal family q_ψ(θ), the domain of ψ, the ψ
that reproduces the prior, and (for discrete θ) the support with its
probabilities. θ has shape ``[*batch, theta_dim]``: one scalar per episode
(``theta_dim = 1``) for the basic variables, one entry per part for a
:class:`ProductVariable` of independent parts (mass × friction, say); ψ is a
1-D tensor of length ``psi_dim``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import distributions as D

__all__ = ["EnvVariable", "BetaVariable", "DiscreteVariable", "ConstantVariable", "ProductVariable", "DiscreteSupport"]


def _same_value(theta: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """``[..., L]``: whether each θ is each support value, compared in float32 (θ travels as float32, so a
    value like 0.1 arrives as the nearest float32, not as the float64 0.1)."""
    return theta.to(torch.float32).unsqueeze(-1) == values.to(torch.float32)


def _as_float_tensor(value, name: str) -> torch.Tensor:
    try:
        t = torch.as_tensor(value, dtype=torch.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a number or a sequence of numbers, got {value!r}") from err
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} must be finite, got {t.tolist()}")
    return t


@dataclass(frozen=True)
class DiscreteSupport:
    """The finite support of a discrete θ.

    Attributes:
        values: A ``L`` tensor of the θ values (``L x theta_dim`` for a :class:`ProductVariable`:
            every combination of its parts' values, the first part varying slowest).
        probs: A ``L`` tensor of their probabilities under p(θ).
    """

    values: torch.Tensor
    probs: torch.Tensor


class EnvVariable(abc.ABC):
    """An environment variable θ with a true distribution and a sampling family."""

    #: Number of entries of ψ.
    psi_dim: int
    #: True when θ takes finitely many values.
    is_discrete: bool
    #: Number of entries of θ (1: a scalar per episode).
    theta_dim: int = 1
    #: True when every ψ in the box :attr:`psi_bounds` is valid (False for a probability vector on a simplex).
    psi_is_box: bool = True

    @property
    @abc.abstractmethod
    def prior(self) -> D.Distribution:
        """p(θ), a distribution over scalars."""

    @abc.abstractmethod
    def _proposal(self, psi: torch.Tensor) -> D.Distribution:
        """q_ψ for an already validated ψ."""

    @property
    @abc.abstractmethod
    def psi_bounds(self) -> torch.Tensor:
        """A ``2 x psi_dim`` tensor: lower bounds in row 0, upper bounds in row 1."""

    @property
    @abc.abstractmethod
    def true_psi(self) -> torch.Tensor:
        """The ψ for which q_ψ equals p(θ) (a ``psi_dim`` tensor)."""

    @property
    @abc.abstractmethod
    def support(self):
        """For discrete θ a :class:`DiscreteSupport`; for continuous θ the interval ``(low, high)``."""

    @property
    def psi_names(self) -> list[str]:
        """Column names of ψ, for logs (``psi_0``, ``psi_1``, ...)."""
        return [f"psi_{i}" for i in range(self.psi_dim)]

    def validate_psi(self, psi, name: str = "psi") -> torch.Tensor:
        """Checks ψ's shape and bounds and returns it as a float64 ``psi_dim`` tensor.

        Raises:
            ValueError: if ψ has the wrong shape or lies outside :attr:`psi_bounds`.
        """
        t = _as_float_tensor(psi, name)
        if t.ndim == 0:
            t = t.reshape(1)
        if t.shape != (self.psi_dim,):
            raise ValueError(
                f"{name} must have shape ({self.psi_dim},) for {type(self).__name__}, got shape {tuple(t.shape)}"
            )
        lo, hi = self.psi_bounds.to(torch.float64)
        if (t < lo).any() or (t > hi).any():
            raise ValueError(
                f"{name}={t.tolist()} lies outside the bounds of {type(self).__name__}: "
                f"lower {lo.tolist()}, upper {hi.tolist()}"
            )
        return t

    def proposal(self, psi, *, validate: bool = True) -> D.Distribution:
        """q_ψ(θ), a distribution over scalars; raises ``ValueError`` for a bad ψ.

        ``validate=False`` takes ``psi`` as it is (a float64 tensor already known to be valid), so that the
        distribution is a differentiable function of it, e.g. under ``torch.func.grad`` (OFFER's score of ψ)."""
        return self._proposal(self.validate_psi(psi) if validate else psi)

    def sample(self, psi, shape: Sequence[int], generator: torch.Generator | None = None) -> torch.Tensor:
        """Draws θ ~ q_ψ.

        Args:
            psi: ψ, validated.
            shape: The batch shape; the result has shape ``[*shape, 1]``.
            generator: Source of randomness. torch.distributions do not accept
                generators, so a seed is drawn from it and the draw is made in a
                forked state of the CPU generator: the global RNG is untouched
                (only the CPU generator is seeded, not the accelerators' lazily
                seeded ones, which ``torch.manual_seed`` would change for good
                and which would cost a queue per call).

        Returns:
            A ``[*shape, 1]`` float32 tensor.
        """
        dist = self.proposal(psi)
        shape = torch.Size(shape)
        if generator is None:
            return dist.sample(shape).to(torch.float32).unsqueeze(-1)
        seed = int(torch.randint(0, 2**62, (1,), generator=generator))
        with torch.random.fork_rng(devices=[]):
            torch.default_generator.manual_seed(seed)
            theta = dist.sample(shape)
        return theta.to(torch.float32).unsqueeze(-1)

    def sample_psi_uniform(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """A ψ drawn uniformly from the ψ domain (a ``psi_dim`` float64 tensor)."""
        lo, hi = self.psi_bounds.to(torch.float64)
        u = torch.rand(self.psi_dim, generator=generator, dtype=torch.float64)
        return lo + (hi - lo) * u

    def exact_theta(self, theta) -> torch.Tensor:
        """θ in float64 as the variable defines it: θ travels through envs as float32, so a support value like 0.2
        arrives as the nearest float32 (0.2000000030); a discrete variable's value comes back as its float64
        support value, a continuous one's widened as it is. ``theta``: ``[..., theta_dim]`` (or ``[...]`` for a
        scalar θ)."""
        t = torch.as_tensor(theta).to(torch.float64)
        if not self.is_discrete:
            return t
        values = self.support.values.to(torch.float64).reshape(-1)
        match = _same_value(t, values)  # [..., L]
        exact = values[match.to(torch.int8).argmax(-1)]
        return torch.where(match.any(-1), exact, t)

    def validate_theta(self, theta, name: str = "theta") -> torch.Tensor:
        """Checks that every θ lies in the support; returns a float32 tensor (of the given shape)."""
        t = _as_float_tensor(theta, name)
        return self._check_theta_values(t, name).to(torch.float32)

    def _check_theta_values(self, t: torch.Tensor, name: str) -> torch.Tensor:
        if self.is_discrete:
            vals = self.support.values.to(torch.float64)
            ok = _same_value(t, vals).any(-1)
            if not ok.all():
                raise ValueError(f"{name} must take values in {vals.tolist()}, got {t.unique().tolist()}")
        else:
            lo, hi = self.support
            if (t < lo).any() or (t > hi).any():
                raise ValueError(f"{name} must lie in [{lo}, {hi}], got values in [{t.min()}, {t.max()}]")
        return t


class BetaVariable(EnvVariable):
    """A continuous θ ∈ [0, 1] with p(θ) = Beta(a, b) and q_ψ = Beta(ψ₁, ψ₂).

    Args:
        prior_concentration: ``(a, b)`` of the true distribution (cliff walker: (2, 1)).
        psi_low, psi_high: The ψ domain, the same for both entries (default [0.1, 5]).
    """

    is_discrete = False
    psi_dim = 2

    def __init__(self, prior_concentration=(2.0, 1.0), psi_low: float = 0.1, psi_high: float = 5.0):
        conc = _as_float_tensor(prior_concentration, "prior_concentration")
        if conc.shape != (2,) or (conc <= 0).any():
            raise ValueError(f"prior_concentration must be two positive numbers (a, b), got {conc.tolist()}")
        if not (0 < float(psi_low) < float(psi_high)):
            raise ValueError(f"psi_low and psi_high must satisfy 0 < psi_low < psi_high, got {psi_low}, {psi_high}")
        self._conc = conc
        self._bounds = torch.tensor([[float(psi_low)] * 2, [float(psi_high)] * 2], dtype=torch.float64)
        if (conc < self._bounds[0]).any() or (conc > self._bounds[1]).any():
            raise ValueError(
                f"prior_concentration {conc.tolist()} must lie inside the psi domain "
                f"[{psi_low}, {psi_high}] so that Naive sampling is a valid psi"
            )

    @property
    def prior(self) -> D.Distribution:
        return D.Beta(self._conc[0], self._conc[1])

    def _proposal(self, psi):
        return D.Beta(psi[0], psi[1])

    @property
    def psi_bounds(self):
        return self._bounds.clone()

    @property
    def true_psi(self):
        return self._conc.clone()

    @property
    def support(self):
        return (0.0, 1.0)

    @property
    def psi_names(self):
        return ["psi_alpha", "psi_beta"]

    def __repr__(self):
        return f"BetaVariable(prior=Beta{tuple(self._conc.tolist())}, psi_bounds={self._bounds.tolist()})"


class DiscreteVariable(EnvVariable):
    """A θ with finite support.

    With two values ψ is the probability of the rare value (the one with the
    smaller prior probability, or ``rare_index``), ψ ∈ [0, 1]. With more values
    ψ is the vector of probabilities (on the simplex).

    Args:
        values: The ``L`` support values (distinct).
        probs: Their probabilities under p(θ) (positive, summing to 1).
        rare_index: For two values, which one ψ refers to (default: the less likely).
    """

    is_discrete = True

    def __init__(self, values, probs, rare_index: int | None = None):
        vals = _as_float_tensor(values, "values").flatten()
        p = _as_float_tensor(probs, "probs").flatten()
        if vals.numel() < 2:
            raise ValueError(f"values must hold at least two distinct values, got {vals.tolist()}")
        if vals.unique().numel() != vals.numel():
            raise ValueError(f"values must be distinct, got {vals.tolist()}")
        if p.shape != vals.shape:
            raise ValueError(f"probs must have one entry per value ({vals.numel()}), got {p.numel()}")
        if (p <= 0).any() or abs(float(p.sum()) - 1.0) > 1e-6:
            raise ValueError(f"probs must be positive and sum to 1, got {p.tolist()}")
        self._values = vals
        self._probs = p / p.sum()
        self.binary = vals.numel() == 2
        if self.binary:
            if rare_index is None:
                rare_index = int(torch.argmin(self._probs))
            if rare_index not in (0, 1):
                raise ValueError(f"rare_index must be 0 or 1 for two values, got {rare_index}")
            self.rare_index = rare_index
            self.psi_dim = 1
        else:
            if rare_index is not None:
                raise ValueError("rare_index is only meaningful for two values")
            self.rare_index = None
            self.psi_dim = vals.numel()
        self.psi_is_box = self.binary  # more values: ψ is a probability vector (the simplex, not the box)

    def _probs_from_psi(self, psi: torch.Tensor) -> torch.Tensor:
        if self.binary:
            q = torch.empty(2, dtype=torch.float64)
            q[self.rare_index] = psi[0]
            q[1 - self.rare_index] = 1 - psi[0]
            return q
        return psi

    def validate_psi(self, psi, name: str = "psi"):
        t = super().validate_psi(psi, name)
        if not self.binary and abs(float(t.sum()) - 1.0) > 1e-6:
            raise ValueError(f"{name} must be a probability vector summing to 1, got sum {float(t.sum())}")
        return t

    def sample_psi_uniform(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """A ψ drawn uniformly from the ψ domain: the interval for two values, a flat Dirichlet draw on the
        simplex for more."""
        if self.binary:
            return super().sample_psi_uniform(generator)
        e = -torch.log(torch.rand(self.psi_dim, generator=generator, dtype=torch.float64))
        return e / e.sum()

    def probs_of(self, psi, *, validate: bool = True) -> torch.Tensor:
        """The ``L`` probabilities of the support under q_ψ (``validate=False``: ``psi`` as it is, differentiably;
        see :meth:`EnvVariable.proposal`)."""
        return self._probs_from_psi(self.validate_psi(psi) if validate else psi)

    @property
    def prior(self):
        return _DiscreteValues(self._values, self._probs)

    def _proposal(self, psi):
        return _DiscreteValues(self._values, self._probs_from_psi(psi))

    @property
    def psi_bounds(self):
        return torch.stack([torch.zeros(self.psi_dim), torch.ones(self.psi_dim)]).to(torch.float64)

    @property
    def true_psi(self):
        if self.binary:
            return self._probs[self.rare_index].reshape(1).clone()
        return self._probs.clone()

    @property
    def support(self):
        return DiscreteSupport(self._values.clone(), self._probs.clone())

    @property
    def psi_names(self):
        if self.binary:
            return [f"psi_p{self._values[self.rare_index].item():g}"]
        return [f"psi_p{v:g}" for v in self._values.tolist()]

    def __repr__(self):
        return f"DiscreteVariable(values={self._values.tolist()}, probs={self._probs.tolist()})"


class ConstantVariable(EnvVariable):
    """θ fixed at one value: a task without an environment variable (ψ is empty, ``psi_dim = 0``).

    It lets the standard tasks run through the same loop, sampler and J estimator as the SRE tasks;
    only the schedules that do not need a ψ to choose (Naive) make sense with it.
    """

    is_discrete = True
    psi_dim = 0

    def __init__(self, value: float = 0.0):
        v = _as_float_tensor(value, "value")
        if v.numel() != 1:
            raise ValueError(f"value must be one number, got {v.tolist()}")
        self._values = v.reshape(1)
        self._probs = torch.ones(1, dtype=torch.float64)

    @property
    def prior(self):
        return _DiscreteValues(self._values, self._probs)

    def _proposal(self, psi):
        return _DiscreteValues(self._values, self._probs)

    @property
    def psi_bounds(self):
        return torch.zeros(2, 0, dtype=torch.float64)

    @property
    def true_psi(self):
        return torch.zeros(0, dtype=torch.float64)

    @property
    def support(self):
        return DiscreteSupport(self._values.clone(), self._probs.clone())

    @property
    def psi_names(self):
        return []

    def __repr__(self):
        return f"ConstantVariable(value={self._values.item():g})"


class ProductVariable(EnvVariable):
    """θ = (θ_1, …, θ_k) with independent parts: p(θ) = Π p_i(θ_i), q_ψ(θ) = Π q_{ψ_i}(θ_i), ψ = (ψ_1, …, ψ_k).

    θ has shape ``[*batch, k]`` (column i is part i), ψ is the concatenation of the
    parts' ψ with each part's bounds, and each piece of ψ is validated by its part
    (a bad piece is reported with the part's name). θ is discrete when every part
    is; its support is then every combination of the parts' values.

    Args:
        parts: The scalar variables, at least two (a ``ProductVariable`` among them
            contributes its parts).
        names: One name per part (default ``theta0``, ``theta1``, ...), used in ψ's
            column names (``psi_<name>_<the part's name>``, e.g. ``psi_mass_alpha``) and in errors.

    Example::

        theta = ProductVariable([BetaVariable((2, 2)), DiscreteVariable([1.0, 0.2], [0.95, 0.05])],
                                names=["mass", "friction"])     # ψ = (α, β, q(friction = 0.2))
    """

    def __init__(self, parts, names=None):
        try:
            parts = list(parts)
        except TypeError as err:
            raise ValueError(f"parts must be a sequence of EnvVariables, got {type(parts).__name__}") from err
        if names is not None:
            if isinstance(names, str):
                raise ValueError(f"names must hold one name per part ({len(parts)}), got {names!r}")
            names = list(names)
            if len(names) != len(parts):
                raise ValueError(f"names must hold one name per part ({len(parts)}), got {names!r}")
        flat_parts, flat_names = [], []
        for i, part in enumerate(parts):
            if not isinstance(part, EnvVariable):
                raise ValueError(f"parts[{i}] must be an EnvVariable, got {type(part).__name__}")
            if isinstance(part, ProductVariable):
                prefix = f"theta{i}_" if names is None else f"{names[i]}_"
                flat_parts += part.parts
                flat_names += [prefix + n for n in part.names]
            else:
                flat_parts.append(part)
                flat_names.append(f"theta{i}" if names is None else names[i])
        if len(flat_parts) < 2:
            raise ValueError(
                f"parts must hold at least two variables (one is the variable itself), got {len(flat_parts)}"
            )
        for n in flat_names:
            if not isinstance(n, str) or not n or not n.replace("_", "").isalnum():
                raise ValueError(f"names must be non-empty strings of letters, digits and '_', got {n!r}")
        if len(set(flat_names)) != len(flat_names):
            raise ValueError(f"names must be distinct, got {flat_names}")
        self.parts: list[EnvVariable] = flat_parts
        self.names: list[str] = flat_names
        self.theta_dim = len(flat_parts)
        self.psi_dim = sum(p.psi_dim for p in flat_parts)
        self.is_discrete = all(p.is_discrete for p in flat_parts)
        self.psi_is_box = all(p.psi_is_box for p in flat_parts)
        ends = torch.tensor([p.psi_dim for p in flat_parts]).cumsum(0).tolist()
        self._slices = [slice(e - p.psi_dim, e) for e, p in zip(ends, flat_parts)]

    def split_psi(self, psi) -> list[torch.Tensor]:
        """ψ's pieces, one per part (validated)."""
        t = self.validate_psi(psi)
        return [t[s] for s in self._slices]

    def validate_psi(self, psi, name: str = "psi") -> torch.Tensor:
        t = _as_float_tensor(psi, name)
        if t.ndim == 0:
            t = t.reshape(1)
        if t.shape != (self.psi_dim,):
            raise ValueError(
                f"{name} must have shape ({self.psi_dim},) for {self!r} (the parts' ψ concatenated: "
                f"{self.psi_names}), got shape {tuple(t.shape)}"
            )
        for part, s, n in zip(self.parts, self._slices, self.names):
            part.validate_psi(t[s], f"{name}[{s.start}:{s.stop}] (part {n!r})")
        return t

    @property
    def prior(self) -> D.Distribution:
        return _ProductDistribution([p.prior for p in self.parts])

    def _proposal(self, psi):
        return _ProductDistribution([p._proposal(psi[s]) for p, s in zip(self.parts, self._slices)])

    def sample(self, psi, shape: Sequence[int], generator: torch.Generator | None = None) -> torch.Tensor:
        """Draws θ ~ q_ψ part by part (each part's draw as :meth:`EnvVariable.sample`): ``[*shape, k]`` float32."""
        pieces = self.split_psi(psi)
        return torch.cat([p.sample(x, shape, generator) for p, x in zip(self.parts, pieces)], -1)

    def sample_psi_uniform(self, generator: torch.Generator | None = None) -> torch.Tensor:
        return torch.cat([p.sample_psi_uniform(generator) for p in self.parts])

    def exact_theta(self, theta) -> torch.Tensor:
        """Each part's entry of θ (``[..., k]``) in float64 as that part defines it
        (:meth:`EnvVariable.exact_theta`)."""
        t = torch.as_tensor(theta)
        if t.shape[-1:] != (len(self.parts),):
            raise ValueError(
                f"theta must have {len(self.parts)} entries (one per part) in its last dimension, got "
                f"shape {tuple(t.shape)}"
            )
        return torch.stack([p.exact_theta(t[..., i]) for i, p in enumerate(self.parts)], -1)

    @property
    def psi_bounds(self):
        return torch.cat([p.psi_bounds.to(torch.float64) for p in self.parts], 1)

    @property
    def true_psi(self):
        return torch.cat([p.true_psi.to(torch.float64) for p in self.parts])

    @property
    def support(self):
        """A :class:`DiscreteSupport` over every combination of values (``L x k`` values) when every part is
        discrete; otherwise the list of the parts' supports."""
        supports = [p.support for p in self.parts]
        if not self.is_discrete:
            return supports
        values = torch.cartesian_prod(*[s.values.to(torch.float64) for s in supports]).reshape(-1, self.theta_dim)
        probs = torch.cartesian_prod(*[s.probs.to(torch.float64) for s in supports]).reshape(-1, self.theta_dim)
        return DiscreteSupport(values, probs.prod(-1))

    @property
    def psi_names(self):
        return [
            f"psi_{n}_{c[4:] if c.startswith('psi_') else c}"
            for p, n in zip(self.parts, self.names)
            for c in p.psi_names
        ]

    def _check_theta_values(self, t: torch.Tensor, name: str) -> torch.Tensor:
        if t.ndim == 0 or t.shape[-1] != self.theta_dim:
            raise ValueError(
                f"{name} must have a last dimension of {self.theta_dim} (one entry per part "
                f"{self.names}), got shape {tuple(t.shape)}"
            )
        for i, (part, n) in enumerate(zip(self.parts, self.names)):
            part._check_theta_values(t[..., i], f"{name}[..., {i}] (part {n!r})")
        return t

    def __repr__(self):
        return "ProductVariable(" + ", ".join(f"{n}={p!r}" for n, p in zip(self.names, self.parts)) + ")"


class _ProductDistribution(D.Distribution):
    """Independent scalar distributions side by side: samples ``[..., k]``, log-densities summed."""

    arg_constraints = {}

    def __init__(self, dists: list[D.Distribution]):
        self.dists = dists
        super().__init__(batch_shape=torch.Size(), event_shape=torch.Size([len(dists)]), validate_args=False)

    def sample(self, sample_shape=torch.Size()):
        return torch.stack([d.sample(sample_shape).to(torch.float64) for d in self.dists], -1)

    def log_prob(self, value):
        return sum(d.log_prob(value[..., i]) for i, d in enumerate(self.dists))

    @property
    def mean(self):
        return torch.stack([torch.as_tensor(d.mean, dtype=torch.float64) for d in self.dists])


class _DiscreteValues(D.Distribution):
    """A categorical distribution over arbitrary scalar values."""

    arg_constraints = {}

    def __init__(self, values: torch.Tensor, probs: torch.Tensor):
        self.values = values
        self.cat = D.Categorical(probs=probs)
        super().__init__(batch_shape=torch.Size(), validate_args=False)

    def sample(self, sample_shape=torch.Size()):
        return self.values[self.cat.sample(sample_shape)]

    def log_prob(self, value):
        same = _same_value(value, self.values)
        idx = same.to(torch.int64).argmax(-1)
        lp = self.cat.log_prob(idx)
        member = same.any(-1)
        return torch.where(member, lp, torch.full_like(lp, -float("inf")))

    @property
    def mean(self):
        return (self.cat.probs * self.values).sum()

    @property
    def probs(self):
        return self.cat.probs
