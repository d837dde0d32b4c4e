"""Results: load run folders, quartile tables, learning-curve plots."""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from torchrl_fpo.evaluation import theta_from_tag

__all__ = ["load_runs", "read_metrics", "label_variants", "quartiles", "results_table", "format_markdown", "per_theta_markdown",
           "plot_learning_curves", "common_iterations", "plot_psi_mean", "unfinished_runs", "experiment_readme",
           "final_velocities", "final_theta_profile", "final_action_ratio", "plot_velocity_histograms",
           "statistics_markdown"]


def load_runs(root: str | Path) -> list[dict]:
    """Every run folder under ``root`` (a folder with ``summary.json``): the summary plus its metrics rows.

    Folders set aside by ``resume=never`` (``<name>.old-<time>``) are not runs of the folder and are skipped; a
    run saved under a method's earlier name is listed under today's (:func:`~torchrl_fpo.runs.upgrade_method_name`)."""
    from torchrl_fpo.runs import upgrade_method_name

    runs = []
    for summary_path in sorted(Path(root).rglob("summary.json")):
        if any(".old-" in part for part in summary_path.relative_to(root).parts):
            continue  # a run folder set aside by resume=never
        with open(summary_path) as f:
            summary = json.load(f)
        metrics_path = summary_path.with_name("metrics.csv")
        rows = read_metrics(metrics_path) if metrics_path.exists() else []
        if isinstance(summary.get("method"), str):  # a run saved under a method's earlier name reads as today's
            summary["method"] = upgrade_method_name(summary["method"], summary.get("config", {}))
        runs.append({**summary, "metrics": rows, "path": str(summary_path.parent)})
    return runs


# Config keys that differ between the seeds of one setting without making it another setting.
# (env.ucb_fit_max_points, env.ucb_refit_every and env.bo_psi_search act only through the UCB surrogate's
# fit_max_points and refit_every and the BO schedule's psi_search, which are compared.)
_NEUTRAL = {"seed", "output_dir", "progress", "threads", "resume", "checkpoint_every", "policy_every",
            "env.options.num_threads",
            "env.options.num_processes", "env.options.row_backend", "env.ucb_fit_max_points", "env.ucb_refit_every",
            "env.bo_psi_search"}


def label_variants(runs: list[dict]) -> list[dict]:
    """Runs of one method trained with different settings (a multirun over ``optimizer.max_kl=0.01,0.02``, say)
    relabelled ``method[max_kl=0.02]`` by the settings that differ, so that no report pools them.

    Raises:
        ValueError: if two runs have the same setting and seed (the same run twice).
    """
    from torchrl_fpo.runs import flatten_config, upgrade_config

    def setting(r):
        flat = flatten_config(upgrade_config(r.get("config", {})))
        return {k: v for k, v in flat.items() if k not in _NEUTRAL and not k.startswith("logger.")
                and not k.endswith(".seed")}

    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in runs:
        groups[(r["env"], r["method"])].append(r)
    out = []
    for (_, method), rs in groups.items():
        settings = [setting(r) for r in rs]
        keys = sorted({k for s in settings for k in s if any(s.get(k) != t.get(k) for t in settings)})
        seen: dict[tuple, str] = {}
        for r, s in zip(rs, settings):
            label = method if not keys else method + "[" + ",".join(f"{k.split('.')[-1]}={s.get(k)}" for k in keys) + "]"
            if (label, r["seed"]) in seen:
                raise ValueError(f"two runs of {label} with seed {r['seed']}: {seen[(label, r['seed'])]} and "
                                 f"{r['path']} (the same run twice; remove one)")
            seen[(label, r["seed"])] = r["path"]
            out.append({**r, "method": label})
    return out


def read_metrics(path: str | Path) -> list[dict]:
    """The rows of a run's ``metrics.csv`` as floats (an empty cell: NaN, an iteration without that figure).

    Raises:
        ValueError: naming the file, the line and the column, for a row with too many or too few cells or a cell
            that is not a number (a hand-edited file).
    """
    rows = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        for r in reader:
            line = reader.line_num
            if None in r:
                raise ValueError(f"{path}, line {line}: {len(r) - 1 + len(r[None])} cells for the header's "
                                 f"{len(reader.fieldnames)} columns")
            missing = [k for k, v in r.items() if v is None]
            if missing:
                raise ValueError(f"{path}, line {line}: no cell for the columns {missing}")
            row = {}
            for k, v in r.items():
                try:
                    row[k] = float(v) if v.strip() != "" else float("nan")
                except ValueError:
                    raise ValueError(f"{path}, line {line}, column {k!r}: {v!r} is not a number") from None
            rows.append(row)
    return rows


def quartiles(values: Sequence[float]) -> tuple[float, float, float]:
    """(Q1, median, Q3) with linear interpolation (numpy's default)."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        raise ValueError("quartiles need at least one value")
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return float(q1), float(med), float(q3)


def results_table(runs: Iterable[dict], key: str = "final_J") -> list[dict]:
    """One row per (env, method): seeds, Q1 / median / Q3 of ``key``, mean wall time."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in runs:
        groups[(r["env"], r["method"])].append(r)
    table = []
    for (env, method), rs in sorted(groups.items()):
        q1, med, q3 = quartiles([r[key] for r in rs])
        table.append({
            "env": env, "method": method, "seeds": len(rs), "q1": q1, "median": med, "q3": q3,
            "mean_action_median": quartiles([r["final_J_mean_action"] for r in rs])[1]
            if all("final_J_mean_action" in r for r in rs) else float("nan"),
            "iterations": sorted({r["iterations"] for r in rs}),
            "env_steps": float(np.median([r["env_steps"] for r in rs])),
            "wall_s": float(np.mean([r["wall_s"] for r in rs])),
            # the training time over every resumed segment (wall_s is the last process's only)
            "train_wall_s": float(np.mean([r["train_wall_s"] for r in rs])) if all("train_wall_s" in r for r in rs)
            else None,
        })
    return table


def format_markdown(table: list[dict], paper: dict[str, str] | None = None) -> str:
    """A markdown table; ``paper`` maps method name to the paper's ``"Q1 / median / Q3"`` string."""
    training = bool(table) and all(row.get("train_wall_s") is not None for row in table)
    head = ("| method | seeds | Q1 / median / Q3 of final J | median J of the mean action | iterations | "
            + ("training s / run |" if training else "wall s / run |"))
    sep = "|---|---|---|---|---|---|"
    if paper is not None:
        head += " paper (Q1 / median / Q3) |"
        sep += "---|"
    lines = [head, sep]
    for row in table:
        line = (f"| {row['method']} | {row['seeds']} | {row['q1']:.1f} / {row['median']:.1f} / {row['q3']:.1f} | "
                f"{row['mean_action_median']:.1f} | {','.join(map(str, row['iterations']))} | "
                f"{row['train_wall_s'] if training else row['wall_s']:.0f} |")
        if paper is not None:
            line += f" {paper.get(row['method'], '–')} |"
        lines.append(line)
    return "\n".join(lines)


def statistics_markdown(comparison: dict) -> str:
    """The statistics table of :func:`torchrl_fpo.statistics.compare_methods`' result, with what it means and,
    where there is a reference and another method, one sentence on what the intervals say."""
    from torchrl_fpo.statistics import CONFIDENCE, MIN_RUNS, RESAMPLES, few_seeds_caveat

    ref = comparison["reference"]
    pct = f"{CONFIDENCE:.0%}"
    head = f"| method | seeds | IQM of final J [{pct} CI] | median [{pct} CI] |"
    sep = "|---|---|---|---|"
    if ref is not None:
        head += f" P({ref} > method) [{pct} CI] |"
        sep += "---|"
    lines = [f"Statistics of final J over the seeds: the interquartile mean (IQM, the mean of the middle half of "
             f"the runs), the median and, against `{ref}`, the probability of improvement P({ref} > X), the chance "
             f"that a run of `{ref}` ends above a run of X (0.5: a tie); each with its {pct} percentile-bootstrap "
             f"interval ({RESAMPLES:,} resamples of each method's runs; Agarwal et al., NeurIPS 2021)."
             if ref is not None else
             f"Statistics of final J over the seeds: the interquartile mean (IQM, the mean of the middle half of the "
             f"runs) and the median, each with its {pct} percentile-bootstrap interval ({RESAMPLES:,} resamples; "
             "Agarwal et al., NeurIPS 2021).", "", head, sep]
    for method, row in comparison["methods"].items():
        line = f"| {method} | {row['seeds']} | {row['iqm'].format()} | {row['median'].format()} |"
        if ref is not None:
            line += f" {row['improvement'].format(2)} |" if "improvement" in row else " – |"
        lines.append(line)
    verdict = comparison.get("verdict")
    if verdict is not None:
        others = [m for m in comparison["methods"] if m != ref and not m.startswith("fpo")]
        what = {"supported": "every interval of P lies above 0.5",
                "contradicted": "some interval of P lies below 0.5: "
                                + ", ".join(f"`{m}`" for m in others if comparison["methods"][m]["improvement"].high < 0.5)
                                + " ends higher",
                "undecided": "some interval of P reaches 0.5 or below: "
                             + ", ".join(f"`{m}`" for m in others
                                         if comparison["methods"][m]["improvement"].low <= 0.5),
                "too few runs": f"fewer than {MIN_RUNS} runs of "
                                + ", ".join(f"`{m}`" for m in [ref, *others]
                                            if comparison["methods"][m]["seeds"] < MIN_RUNS)
                                + ": no interval to read yet"}[verdict]
        caveat = few_seeds_caveat({m: comparison["methods"][m]["seeds"] for m in [ref, *others]})
        said = "not yet decided" if verdict == "too few runs" else verdict
        lines += ["", f"That `{ref}` beats every baseline here (every method but FPO's) is **{said}** at these "
                      f"seeds ({what})" + (f"; but {caveat}." if caveat and verdict != "too few runs" else ".")]
    return "\n".join(lines)


def paired_comparison_markdown(runs: Iterable[dict], reference: Iterable[dict], name: str, reference_name: str,
                               key: str = "final_J") -> str:
    """A table of each method that both sets of runs hold, seed for seed: the seeds they share, ``key`` of each
    run of ``runs`` beside the same method and seed of ``reference``, the median of each over the shared seeds and
    the median of the per-seed differences (``runs`` minus ``reference``). Seeds of a compared method that only one
    set holds, and the methods only one set holds, are left out of the table and named under it. Empty if no
    method and seed is shared.

    Raises:
        ValueError: if a set holds two runs of one method and seed (label them apart first, see
            :func:`label_variants`).
    """
    def index(rs, what):
        out: dict[tuple, dict] = {}
        for r in rs:
            k = (r["method"], r["seed"])
            if k in out:
                raise ValueError(f"{what} holds two runs of {k[0]} seed {k[1]}: {out[k]['path']} and {r['path']}")
            out[k] = r
        return out

    a, b = index(runs, name), index(reference, reference_name)
    shared = sorted(set(a) & set(b))
    if not shared:
        return ""
    lines = [f"| method | seeds | {name}: median | {reference_name}: median | median of the differences | "
             f"per seed ({name} / {reference_name}) |", "|---|---|---|---|---|---|"]
    for method in sorted({m for m, _ in shared}):
        seeds = [s for m, s in shared if m == method]
        x = np.array([a[(method, s)][key] for s in seeds], dtype=float)
        y = np.array([b[(method, s)][key] for s in seeds], dtype=float)
        pairs = "; ".join(f"{s}: {u:.1f} / {v:.1f}" for s, u, v in zip(seeds, x, y))
        lines.append(f"| {method} | {len(seeds)} | {np.median(x):.1f} | {np.median(y):.1f} | "
                     f"{np.median(x - y):+.1f} | {pairs} |")
    methods = {m for m, _ in shared}
    alone = [(m, s, name) for m, s in sorted(set(a) - set(b)) if m in methods] + \
        [(m, s, reference_name) for m, s in sorted(set(b) - set(a)) if m in methods]
    notes = []
    if alone:
        notes.append("Seeds in one set only: " + "; ".join(f"{m} seed {s} ({w})" for m, s, w in alone) + ".")
    for label, rs in ((name, a), (reference_name, b)):
        only = sorted({m for m, _ in rs} - methods)
        if only:
            notes.append(f"Methods only in {label}: {', '.join(only)}.")
    return "\n".join(lines + ([""] + notes if notes else []))


_PER_THETA = (("R", "return"), ("len", "episode length"), ("v", "forward velocity"),
              ("events", "rare-event steps per episode"))


def _theta_label(value) -> str:
    return f"{value:g}" if isinstance(value, float) else "(" + ", ".join(f"{v:g}" for v in value) + ")"


def per_theta_markdown(runs: Iterable[dict]) -> str:
    """Median over seeds of each final per-θ diagnostic (``final_R_theta_<θ>`` etc., discrete θ), per method.

    Returns ``""`` when no run has them (continuous θ, or runs from before they were recorded).
    Columns: for each θ value, the mean return, mean episode length and (MuJoCo) mean forward velocity.
    """
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in runs:
        groups[r["method"]].append(r)
    tags = {k[len("final_R_theta_"):] for r in runs for k in r if k.startswith("final_R_theta_")}
    if not tags:
        return ""
    cols = [(f"final_{short}_theta_{t}", f"{name} at θ = {_theta_label(theta_from_tag(t))}")
            for t in sorted(tags, key=theta_from_tag) for short, name in _PER_THETA
            if any(f"final_{short}_theta_{t}" in r for r in runs)]
    lines = ["| method | seeds | " + " | ".join(label for _, label in cols) + " |", "|---|---|" + "---|" * len(cols)]
    for method, rs in sorted(groups.items()):
        cells = []
        for key, _ in cols:
            vals = [r[key] for r in rs if key in r]
            cells.append(f"{float(np.median(vals)):.1f}" + ("" if len(vals) == len(rs) else f" ({len(vals)} runs)")
                         if vals else "–")
        lines.append(f"| {method} | {len(rs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _curves(runs: list[dict], x: str, y: str):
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


def _band_plot(series: dict[str, tuple[np.ndarray, np.ndarray]], path, xlabel: str, ylabel: str, title: str,
               hline: tuple[float, str] | None = None) -> Path:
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
    """The curves of :func:`_curves` (by iteration) at the iterations where every method has an estimate, and a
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
    where = _every(steps.pop()) if len(steps) == 1 else f"{len(grid)} iterations"
    return out, f"J drawn at {where}: where every method estimated it"


def _every(k: int) -> str:
    if k == 1:
        return "every iteration"
    suffix = "th" if 10 <= k % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")
    return f"every {k}{suffix} iteration"


def plot_learning_curves(runs: list[dict], path: str | Path, title: str = "", x: str = "iteration") -> Path:
    """Median and quartile band of J per method against ``x``; saves a PNG. By iteration, the curves are drawn
    at the iterations where every method estimated J (:func:`common_iterations`), the x label saying so."""
    curves, note = _curves(runs, x, "J"), ""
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


def plot_psi_mean(runs: list[dict], path: str | Path, mean_of_psi, prior_mean: float, title: str = "",
                  label: str = "mean of q_ψ", smooth: int = 1) -> Path:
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


def _final_rollout(run: dict, theta, seed: int, file: str = "final_policy.pt"):
    """One batched rollout of a run's final policy (as trained, stochastic; ``file``: another policy of the run
    folder) on fresh rows of the run's task: ``theta`` is a ``K x m`` tensor (m episodes at each of K values);
    returns the ``K·m x T`` TensorDict with ``"mask"`` (:meth:`ExpectedReturn.rollout`), the noise seeded by the
    run's seed plus ``seed``."""
    from torchrl_fpo.runs import load_policy
    from torchrl_fpo.envs import make_base_env
    from torchrl_fpo.evaluation import ExpectedReturn, close_env_if_started

    cfg = run["config"]
    policy = load_policy(run["path"], file)  # first: it imports the modules that registered the run's task
    options = {k: (1 if k in ("num_workers", "num_threads", "num_processes") else v)
               for k, v in cfg["env"]["options"].items()}
    probe, variable = make_base_env(cfg["env"]["name"], 1, **options)
    close_env_if_started(probe)
    ev = ExpectedReturn(lambda b: make_base_env(cfg["env"]["name"], b, seed=int(run["seed"]) + seed, **options)[0],
                        variable, max_steps=int(cfg["env"]["horizon"]), rollouts_per_node=int(theta.shape[1]))
    try:
        return ev.rollout(policy, theta, int(run["seed"]) + seed)
    finally:
        ev.close()


def final_action_ratio(run: dict, observations: Sequence[float], file: str = "final_policy.pt") -> list[float]:
    """The final policy's mean action over its standard deviation, ``loc / scale``, at each of ``observations``
    (a scalar observation and action, e.g. the cliff walker's position): how far the Gaussian policy is from
    sampling an action of the other sign there (|ratio| ≥ 3: less than 0.14 % of its actions). ``file``: another
    policy of the run folder, e.g. ``checkpoint.policy_file(n)``, the one saved after update n."""
    import torch
    from tensordict import TensorDict

    from torchrl_fpo.runs import load_policy

    values = [float(o) for o in observations]
    if not values:
        raise ValueError("observations must name at least one value")
    policy = load_policy(run["path"], file)
    td = TensorDict({"observation": torch.tensor(values, dtype=torch.float32)[:, None]}, batch_size=[len(values)])
    try:
        with torch.no_grad():
            td = policy.module[0](td)
    except RuntimeError as err:
        raise ValueError(f"final_action_ratio needs a policy of a scalar observation: {err}") from err
    loc, scale = td.get("loc"), td.get("scale")
    if loc.shape != (len(values), 1):
        raise ValueError(f"final_action_ratio needs a scalar action, the policy's mean has shape {tuple(loc.shape[1:])}")
    return (loc / scale).squeeze(-1).tolist()


def final_velocities(run: dict, theta: float, episodes: int = 5, seed: int = 70_000) -> np.ndarray:
    """Forward velocities of every step of ``episodes`` episodes of a run's final policy (as trained,
    stochastic) at θ = ``theta``, on fresh rows of the run's task (``x_velocity``, the MuJoCo tasks)."""
    import torch

    td = _final_rollout(run, torch.full((1, episodes), float(theta)), seed)
    if ("next", "x_velocity") not in td.keys(True):
        raise ValueError(f"the task {run['config']['env']['name']!r} does not report x_velocity")
    return td.get(("next", "x_velocity")).squeeze(-1)[td.get("mask")].numpy()


def final_theta_profile(run: dict, thetas: Sequence[float], episodes: int = 20, seed: int = 80_000,
                        file: str = "final_policy.pt") -> list[dict]:
    """What a run's final policy (as trained, stochastic; ``file``: another policy of the run folder, e.g.
    ``checkpoint.policy_file(n)``) does at each θ of ``thetas`` (a scalar θ), over ``episodes`` fresh episodes
    each, all in one batched rollout.

    Returns, per θ: ``theta``; ``return``, the mean episode return; ``terminated``, the share of episodes
    that ended by termination rather than by the horizon (on the cliff walker: fell); ``length``, the mean
    episode length; and, for a one-dimensional observation, ``final_observation``, its mean at the last
    step of the episodes that were not terminated (on the cliff walker: where the walker stands when the
    horizon ends, the policy's chosen distance from the start; ``None`` when every episode terminated), and
    ``below_start``, the share of all the episodes whose last observation is below their first (on the cliff
    walker: walked away from the cliff, where every step's reward, the position, is negative).
    """
    import torch

    from torchrl_fpo.evaluation import ExpectedReturn

    values = [float(t) for t in thetas]
    if not values:
        raise ValueError("thetas must name at least one θ value")
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    K = len(values)
    td = _final_rollout(run, torch.tensor(values, dtype=torch.float64)[:, None].expand(K, episodes).contiguous(),
                        seed, file)
    mask = td.get("mask")
    returns = ExpectedReturn._returns(td).reshape(K, episodes)
    length = mask.sum(1)  # the episode's steps: the mask covers the first episode of each row
    last = (length - 1).clamp(min=0)
    rows = torch.arange(mask.shape[0])
    terminated = td.get(("next", "terminated")).reshape(mask.shape)[rows, last]
    obs = td.get(("next", "observation"))
    final_obs = obs.reshape(*mask.shape, -1)[rows, last] if obs.shape[-1] == 1 else None
    first_obs = td.get("observation").reshape(*mask.shape, -1)[:, 0] if final_obs is not None else None
    out = []
    for k, theta in enumerate(values):
        sl = slice(k * episodes, (k + 1) * episodes)
        kept = ~terminated[sl]
        entry = {"theta": theta, "return": float(returns[k].mean()), "terminated": float(terminated[sl].double().mean()),
                 "length": float(length[sl].double().mean())}
        if final_obs is not None:
            entry["final_observation"] = float(final_obs[sl][kept].double().mean()) if kept.any() else None
            entry["below_start"] = float((final_obs[sl] < first_obs[sl]).double().mean())
        out.append(entry)
    return out


def plot_velocity_histograms(runs: list[dict], path: str | Path, theta: float, title: str = "",
                             episodes: int = 5, marks: Sequence[float] = ()) -> Path:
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


def unfinished_runs(root: str | Path) -> list[dict]:
    """Run folders under ``root`` with a config but no summary (started, not finished): method, seed, the
    last iteration in ``metrics.csv`` and the planned iterations."""
    import yaml

    out = []
    for cfg_path in sorted(Path(root).rglob("config.yaml")):
        d = cfg_path.parent
        if (d / "summary.json").exists() or d.name == ".hydra":
            continue
        cfg = yaml.safe_load(cfg_path.read_text())
        done = 0
        if (d / "metrics.csv").exists():
            with open(d / "metrics.csv") as f:
                done = sum(1 for _ in csv.DictReader(f))
        out.append({"method": cfg["method"]["name"], "seed": cfg["seed"], "iterations_done": done,
                    "iterations": cfg["iterations"], "path": str(d)})
    return out


def _provenance_lines(runs: list[dict]) -> list[str]:
    commits: dict[str, int] = defaultdict(int)
    cpus: dict[str, int] = defaultdict(int)
    dirty = 0
    for r in runs:
        prov = r.get("provenance", {})
        commits[str(prov.get("git_commit"))[:10]] += 1
        dirty += bool(prov.get("git_dirty"))
        kind = prov.get("cpu_kind")
        cpus[f"{prov.get('cpu_model') or 'model not named'}, {kind}" if kind else "not recorded"] += 1
    first = runs[0].get("provenance", {}) if runs else {}
    versions = ", ".join(f"{k} {v}" for k, v in first.get("versions", {}).items())
    lines = ["Commits the runs were started at (runs): " + ", ".join(f"`{c}` ({n})" for c, n in sorted(commits.items()))
             + (f"; {dirty} from a tree with uncommitted changes." if dirty else ".")]
    if versions:
        lines.append(f"Stack (first run): {versions}; Python {first.get('python', '?')}; CPU {first.get('cpu', '?')}.")
    if runs:
        lines.append("CPUs the runs ran on (runs): " + ", ".join(f"{c} ({n})" for c, n in sorted(cpus.items()))
                     + ". A seed repeats its run bit for bit on a CPU of the same kind (vendor and vector "
                     "kernels); on another kind the last bits of the arithmetic differ and the run drifts away from "
                     "the recorded one.")
    lines.append("Each run's `summary.json` holds its full provenance, `resume_log.jsonl` the commits it was resumed at.")
    return lines


def experiment_readme(title: str, runs: list[dict], table_md: str, commands: list[str],
                      unfinished: list[dict], images: Sequence[str] = (), about: str = "",
                      captions: Mapping[str, str] | None = None) -> str:
    """The generated page of an experiment folder: what ran (budgets), how (the commands), the table(s),
    the plots (``captions``: a line under an image, by its name), what is unfinished, and the runs' provenance.
    Every number comes from the run folders."""
    budgets = sorted({(r["iterations"], r["config"].get("batch_size")) for r in runs if "config" in r})
    seeds = defaultdict(list)
    for r in runs:
        seeds[r["method"]].append(r["seed"])
    lines = [f"# {title}", "", "*Generated by `recipes/sweep.py` from the run folders under `runs/` (and `about.md`); "
             "do not edit.*", ""]
    if about.strip():
        lines += [about.strip(), ""]
    if budgets:
        lines.append("Budget: " + "; ".join(f"{it} iterations × {bs:,} steps" if bs else f"{it} iterations"
                                            for it, bs in budgets) + ".")
        lines.append("")
    lines += ["Final J is the policy as trained (stochastic) under p(θ), Q1 / median / Q3 over seeds; the mean "
              "action is the same policy without exploration noise.", "", table_md, ""]
    lines += ["Seeds per method: " + "; ".join(f"{m} {sorted(s)}" for m, s in sorted(seeds.items())) + ".", ""]
    if unfinished:
        lines += ["**Unfinished runs** (not in the table):", ""]
        lines += [f"- {u['method']} seed {u['seed']}: {u['iterations_done']} of {u['iterations']} iterations"
                  for u in unfinished]
        lines.append("")
    for img in images:
        lines += [f"![{img}]({img})", ""]
        if captions and img in captions:
            lines += [captions[img], ""]
    if commands:
        lines += ["Commands (rerunning one skips finished runs and resumes unfinished ones):", "", "```bash",
                  *commands, "```", ""]
    lines += _provenance_lines(runs) + [""]
    return "\n".join(lines)
