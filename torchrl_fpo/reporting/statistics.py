"""How sure a comparison of methods is: the interquartile mean of final J and the probability of improvement,
each with a bootstrap confidence interval (Agarwal, Schwarzer, Castro, Courville & Bellemare, "Deep RL at the
edge of the statistical precipice", NeurIPS 2021).

- The **interquartile mean** (IQM) is the mean of the middle 50 % of the runs (``scipy.stats.trim_mean`` with a
  quarter cut from each end, the paper's definition; with fewer than four runs nothing is cut).
- The **probability of improvement** P(X > Y) is the chance that a run of method X ends above a run of method Y:
  ``(1 / (n·m)) Σ_i Σ_j [1(x_i > y_j) + ½·1(x_i = y_j)]`` over X's n runs and Y's m runs (the Mann–Whitney U
  statistic over n·m). 0.5 is a tie; above 0.5, X tends to end higher.
- The intervals are percentile bootstrap intervals, resampling each method's runs with replacement. The paper's
  *stratified* bootstrap resamples the runs of each task separately; every statistic here is over the runs of one
  task, where that is the plain bootstrap of those runs. Each interval is seeded, so a page regenerates exactly.

These are ``scipy.stats.bootstrap`` with the paper's estimators rather than the ``rliable`` package: rliable 1.2
imports ``arch``, whose release that rliable accepts fails to import alongside pandas 3, and it would bring
arch, pandas, seaborn and absl into the report for four estimators.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy import stats

__all__ = [
    "Estimate",
    "iqm",
    "probability_of_improvement",
    "bootstrap_estimate",
    "iqm_estimate",
    "median_estimate",
    "improvement_estimate",
    "verdict",
    "reference_method",
    "compare_methods",
    "CONFIDENCE",
    "RESAMPLES",
    "FEW_SEEDS",
    "MIN_RUNS",
    "few_seeds_caveat",
]

CONFIDENCE = 0.95
RESAMPLES = 20_000
FEW_SEEDS = 5
"""Below this many runs of a method, a bootstrap interval is not to be trusted: with runs that do not overlap every
resample agrees, and the interval of P(X > Y) has no width whatever the true spread."""
MIN_RUNS = 3
"""Below this many runs of the reference or of a baseline there is no verdict (``"too few runs"``): with one or two
runs each, P(X > Y) takes a handful of values and its interval is whatever those few pairs say."""


def few_seeds_caveat(seeds: dict[str, int]) -> str:
    """A warning naming the methods with fewer than :data:`FEW_SEEDS` runs (empty if none)."""
    few = sorted(m for m, n in seeds.items() if n < FEW_SEEDS)
    if not few:
        return ""
    return (
        f"fewer than {FEW_SEEDS} seeds for {', '.join(f'`{m}`' for m in few)}: too few for the bootstrap "
        "intervals to be trusted (runs that do not overlap give intervals of no width)"
    )


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its confidence interval ``[low, high]``."""

    value: float
    low: float
    high: float

    def format(self, digits: int = 1) -> str:
        """``value [low, high]`` to ``digits`` decimals."""
        return f"{self.value:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"

    def as_dict(self) -> dict:
        return {"value": self.value, "low": self.low, "high": self.high}


def _values(values: Sequence[float], name: str) -> np.ndarray:
    a = np.asarray(values, dtype=float).reshape(-1)
    if a.size == 0:
        raise ValueError(f"{name} needs at least one value")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def iqm(values: Sequence[float], axis: int = -1) -> float | np.ndarray:
    """The interquartile mean: the mean after a quarter of the values is cut from each end."""
    return stats.trim_mean(values, 0.25, axis=axis)


def probability_of_improvement(x: Sequence[float], y: Sequence[float], axis: int = -1) -> float | np.ndarray:
    """P(X > Y): the share of pairs (x_i, y_j) with x_i > y_j, ties counting one half.

    ``x`` and ``y`` may carry leading batch dimensions (the bootstrap's resamples) with the runs along ``axis``."""
    x, y = np.moveaxis(np.asarray(x, dtype=float), axis, -1), np.moveaxis(np.asarray(y, dtype=float), axis, -1)
    diff = x[..., :, None] - y[..., None, :]
    return (diff > 0).mean(axis=(-2, -1)) + 0.5 * (diff == 0).mean(axis=(-2, -1))


def bootstrap_estimate(
    statistic: Callable,
    samples: Sequence[Sequence[float]],
    *,
    confidence: float = CONFIDENCE,
    resamples: int = RESAMPLES,
    seed: int = 0,
) -> Estimate:
    """``statistic(*samples)`` and its percentile bootstrap interval, each sample resampled on its own.

    ``statistic`` takes one array per sample with the runs along its last axis (and any leading resample axes).
    A sample of one run, or of identical runs, has the point estimate as both ends of its interval; a sample of
    one run beside others is held as it is (each of its resamples is that run) while the others are resampled."""
    arrays = [_values(s, "a bootstrap sample") for s in samples]
    value = float(statistic(*arrays, axis=-1))
    if all(np.ptp(a) == 0 for a in arrays):  # nothing to resample: every resample gives the same statistic
        return Estimate(value, value, value)
    varying = [i for i, a in enumerate(arrays) if a.size > 1]  # scipy resamples samples of two runs or more only

    def held(*resampled, axis=-1):
        full, it = [], iter(resampled)
        for i, a in enumerate(arrays):
            full.append(next(it) if i in varying else a)
        return statistic(*full, axis=axis)

    res = stats.bootstrap(
        [arrays[i] for i in varying],
        statistic if len(varying) == len(arrays) else held,
        n_resamples=resamples,
        confidence_level=confidence,
        method="percentile",
        vectorized=True,
        paired=False,
        axis=-1,
        rng=np.random.default_rng(seed),
    )
    return Estimate(value, float(res.confidence_interval.low), float(res.confidence_interval.high))


def iqm_estimate(values: Sequence[float], seed: int = 0) -> Estimate:
    """The IQM of ``values`` with its 95 % bootstrap interval."""
    return bootstrap_estimate(iqm, [values], seed=seed)


def median_estimate(values: Sequence[float], seed: int = 0) -> Estimate:
    """The median of ``values`` with its 95 % bootstrap interval."""
    return bootstrap_estimate(lambda a, axis=-1: np.median(a, axis=axis), [values], seed=seed)


def improvement_estimate(x: Sequence[float], y: Sequence[float], seed: int = 0) -> Estimate:
    """P(X > Y) with its 95 % bootstrap interval (the runs of X and of Y resampled independently)."""
    return bootstrap_estimate(probability_of_improvement, [x, y], seed=seed)


def verdict(improvements: dict[str, Estimate], runs: dict[str, int] | None = None) -> str:
    """What the intervals of P(reference > X), one per other method X, say of "the reference beats every other
    method": ``"supported"`` when every interval lies above 0.5, ``"contradicted"`` when some interval lies below
    0.5, otherwise ``"undecided"``; ``"too few runs"`` when ``runs`` (runs per method, the reference's included)
    has one below :data:`MIN_RUNS`."""
    if not improvements:
        raise ValueError("verdict needs at least one comparison")
    if runs is not None and min(runs.values()) < MIN_RUNS:
        return "too few runs"
    if any(e.high < 0.5 for e in improvements.values()):
        return "contradicted"
    if all(e.low > 0.5 for e in improvements.values()):
        return "supported"
    return "undecided"


def reference_method(methods: Sequence[str]) -> str | None:
    """The method every other is compared with: ``fpo_ucb_s`` where present, else the first FPO method by name,
    else ``None``."""
    if "fpo_ucb_s" in methods:
        return "fpo_ucb_s"
    fpo = sorted(m for m in methods if m.startswith("fpo"))
    return fpo[0] if fpo else None


def compare_methods(finals: dict[str, Sequence[float]], reference: str | None = None) -> dict:
    """Per method (its final J per run): its runs' count, IQM and median with intervals, and P(reference > it) with
    its interval; and, over the baselines (every method whose name does not start with ``fpo``), the
    :func:`verdict` on the reference beating them all.

    ``reference`` defaults to :func:`reference_method`. Returns ``{"reference", "methods": {name: {...}},
    "verdict"}`` (``verdict`` ``None`` without a reference or a baseline)."""
    reference = reference if reference is not None else reference_method(list(finals))
    if reference is not None and reference not in finals:
        raise ValueError(f"reference must be one of the methods {sorted(finals)}, got {reference!r}")
    rows, improvements = {}, {}
    for method, values in sorted(finals.items()):
        row = {"seeds": len(values), "iqm": iqm_estimate(values), "median": median_estimate(values)}
        if reference is not None and method != reference:
            row["improvement"] = improvement_estimate(finals[reference], values)
            if not method.startswith("fpo"):
                improvements[method] = row["improvement"]
        rows[method] = row
    runs = {m: rows[m]["seeds"] for m in [reference, *improvements]} if improvements else None
    return {"reference": reference, "methods": rows, "verdict": verdict(improvements, runs) if improvements else None}
