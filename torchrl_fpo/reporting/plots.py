"""The plots of a report: learning curves (median and quartiles over seeds), the ψ schedule, the velocity
histograms of the final policies."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Sequence

import numpy as np

from torchrl_fpo.rollouts import final_velocities

__all__ = [
    "metric_curves",
    "series_styles",
    "common_iterations",
    "every_label",
    "plot_learning_curves",
    "moving_average",
    "plot_psi_mean",
    "plot_velocity_histograms",
    "LEGEND_INSIDE_MAX",
]


def metric_curves(runs: list[dict], x: str, y: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per method, the median of ``x`` over its seeds and every seed's ``y`` (``seeds x iterations``), over the
    iterations all its runs reached where every seed has a value of ``y``."""
    by_method: dict[str, list[dict]] = defaultdict(list)
    for r in runs:
        if r["metrics"]:
            by_method[r["method"]].append(r)
    out = {}
    for method, rs in sorted(by_method.items()):
        n = min(len(r["metrics"]) for r in rs)
        xs = np.median([[row[x] for row in r["metrics"][:n]] for r in rs], axis=0)
        ys = np.array([[row[y] for row in r["metrics"][:n]] for r in rs], dtype=float)
        keep = np.isfinite(ys).all(0)  # iterations without an estimate (eval_every > 1) log NaN
        out[method] = (xs[keep], ys[:, keep])
    return out


LEGEND_INSIDE_MAX = 6  # more series than this: the legend goes beside the axes


def series_styles(n: int) -> list[tuple[tuple[float, ...], str]]:
    """``(colour, line style)`` for ``n`` series, no two alike: matplotlib's ten default colours (tab10) with solid
    lines, then the same ten dashed, dotted and dash-dotted (with more than ten, the default colour cycle repeats
    a colour on two methods)."""
    import matplotlib

    colors = matplotlib.colormaps["tab10"].colors
    styles = ("-", "--", ":", "-.")
    if not isinstance(n, int) or not 0 <= n <= len(colors) * len(styles):
        raise ValueError(f"n must be an int in [0, {len(colors) * len(styles)}], got {n!r}")
    return [(tuple(colors[i % len(colors)]), styles[i // len(colors)]) for i in range(n)]


def _band_plot(
    series: dict[str, tuple[np.ndarray, np.ndarray]],
    path,
    xlabel: str,
    ylabel: str,
    title: str,
    hline: tuple[float, str] | None = None,
) -> Path:
    """One line (median over rows of ys) and quartile band per entry of ``series``; saves a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    many = len(series) > LEGEND_INSIDE_MAX
    fig, ax = plt.subplots(figsize=(9.5 if many else 7, 4.5))
    if hline is not None:  # drawn first, thin, so a method sitting on it (Naive) stays visible
        ax.axhline(hline[0], color="k", ls=":", lw=1.0, label=hline[1], zorder=1)
    for (label, (xs, ys)), (color, style) in zip(series.items(), series_styles(len(series))):
        q1, med, q3 = np.percentile(ys, [25, 50, 75], axis=0)
        ax.plot(xs, med, label=label, color=color, ls=style)
        ax.fill_between(xs, q1, q3, color=color, alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if many:  # beside the axes: inside, a legend of many methods covers the curves
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small")
    else:
        ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def common_iterations(curves: dict[str, tuple[np.ndarray, np.ndarray]]) -> tuple[dict, str]:
    """The curves of :func:`metric_curves` (by iteration) at the iterations where every method has an estimate, and a
    note saying so (``""`` and the curves unchanged when they already share their iterations, or share fewer
    than two).

    Methods estimate J at different intervals (FPO after every update, its BO needs it; a baseline every 5th or
    10th, ``eval_every``). Drawn as logged, a curve of every iteration shows each estimate's noise where a
    sparser one shows a tenth of it, and the two do not compare; at the shared iterations every point of every
    curve is the same kind of estimate. No value is smoothed or interpolated."""
    if len(curves) < 2:
        return curves, ""
    shared = set.intersection(*({int(v) for v in xs} for xs, _ in curves.values()))
    if len(shared) < 2 or all(len(xs) == len(shared) for xs, _ in curves.values()):
        return curves, ""
    out = {}
    for method, (xs, ys) in curves.items():
        keep = np.isin(xs.astype(int), sorted(shared))
        out[method] = (xs[keep], ys[:, keep])
    grid = sorted(shared)
    steps = set(np.diff(grid).tolist())
    where = every_label(steps.pop()) if len(steps) == 1 else f"{len(grid)} iterations"
    return out, f"J drawn at {where}: where every method estimated it"


def every_label(k: int) -> str:
    """ "every iteration", "every 10th iteration": how often a curve has a point."""
    if k == 1:
        return "every iteration"
    suffix = "th" if 10 <= k % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")
    return f"every {k}{suffix} iteration"


def plot_learning_curves(runs: list[dict], path: str | Path, title: str = "", x: str = "iteration") -> Path:
    """Median and quartile band of J per method against ``x``; saves a PNG. By iteration, the curves are drawn
    at the iterations where every method estimated J (:func:`common_iterations`), the x label saying so."""
    curves, note = metric_curves(runs, x, "J"), ""
    if x == "iteration":
        curves, note = common_iterations(curves)
    series = {f"{m} (n={ys.shape[0]})": (xs, ys) for m, (xs, ys) in curves.items()}
    xlabel = x.replace("_", " ") + (f" ({note})" if note else "")
    return _band_plot(series, path, xlabel, "J (expected return under p(θ))", title)


def moving_average(ys: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over ``window`` steps along the last axis (``"valid"``: ``n − window + 1`` values)."""
    if not isinstance(window, int) or window < 1:
        raise ValueError(f"window must be a positive int, got {window!r}")
    ys = np.asarray(ys, dtype=float)
    if ys.shape[-1] < window:
        raise ValueError(f"window ({window}) is longer than the series ({ys.shape[-1]})")
    c = np.cumsum(np.concatenate([np.zeros((*ys.shape[:-1], 1)), ys], -1), -1)
    return (c[..., window:] - c[..., :-window]) / window


def plot_psi_mean(
    runs: list[dict],
    path: str | Path,
    mean_of_psi,
    prior_mean: float,
    title: str = "",
    label: str = "mean of q_ψ",
    smooth: int = 1,
) -> Path:
    """The mean of q_ψ over iterations per method (median and quartiles over runs), against the mean of p(θ).

    ``smooth > 1`` first takes each run's trailing moving average over that many
    iterations (a BO schedule jumps every iteration; the average shows where it dwells).
    """
    series = {}
    for method in sorted({r["method"] for r in runs if r["metrics"]}):
        rs = [r for r in runs if r["method"] == method and r["metrics"]]
        n = min(len(r["metrics"]) for r in rs)
        ys = np.array([[mean_of_psi(row) for row in r["metrics"][:n]] for r in rs])
        w = min(smooth, n)
        series[method] = (np.arange(w, n + 1), moving_average(ys, w))
    return _band_plot(series, path, "iteration", label, title, hline=(prior_mean, "mean of p(θ)"))


def plot_velocity_histograms(
    runs: list[dict], path: str | Path, theta: float, title: str = "", episodes: int = 5, marks: Sequence[float] = ()
) -> Path:
    """One histogram of forward velocity per method (the paper's appendix figures): every step of
    ``episodes`` episodes of each seed's final policy at θ = ``theta``, seeds pooled; ``marks`` are drawn
    as vertical lines (e.g. the rare target velocity, the fragile threshold)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = sorted({r["method"] for r in runs})
    fig, axes = plt.subplots(len(methods), 1, figsize=(7, 1.6 * len(methods) + 1), sharex=True, squeeze=False)
    for ax, method in zip(axes[:, 0], methods):
        rs = [r for r in runs if r["method"] == method]
        v = np.concatenate([final_velocities(r, theta, episodes) for r in rs])
        ax.hist(v, bins=80, density=True, color="C0", alpha=0.8)
        for m in marks:
            ax.axvline(m, color="k", ls=":", lw=1)
        ax.set_ylabel(f"{method}\n(n={len(rs)})")
    axes[-1, 0].set_xlabel(f"forward velocity (m/s), final policies at θ = {theta:g}, {episodes} episodes per seed")
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
