"""Per-seed diagnostics of the BO methods' runs in an experiment folder: what a weak seed's own metrics say.

    python recipes/diagnose.py experiments/cliff_walker --after 50

For every finished run: its final J; the median, over the iterations after ``--after``, of the J estimate's
error (``J_error``: for Gauss–Kronrod, Σ |K15 − G7| over the final intervals, large when J(θ) is not smooth in
θ, e.g. when the policy falls at some θ and not at others), of the GP's fitted noise, output scale and
lengthscales (UCB's ``gp_*`` columns, FITBO's ``fitbo_*`` sample medians), of the acquisition's value and of
the share of the training batch's episodes that terminated (``batch_terminated``; on the cliff walker: fell);
the share of those iterations whose ψ equals the run's most frequent ψ (to 2 decimals: a proposal stuck on
one point, e.g. a corner of the box); and the GP fit failures. Per method, the Spearman rank correlation of
the final J with each diagnostic over the seeds. Writes ``<folder>/diagnostics.md`` and ``.json``
(``--out`` to change), with the command.

With ``--ml-refit K``, each BO run's own GP data (its ``bo_data.pt``, else its newest checkpoint) are refitted by
maximum
marginal likelihood (the UCB surrogate's GP and priors) on windows of its most recent K points ending
every K iterations, outputs standardised on the window as FITBO does; the page sets the fitted noise and
iteration lengthscale beside the run's own (FITBO's sample medians, UCB's fit) at the same iterations.
For FITBO, whose noise prior is fixed, this says what noise the run's data support.

With ``--per-theta θ₁ θ₂ …`` (a scalar θ), every run's final policy is rolled out at each of those values
(``--per-theta-episodes`` fresh episodes each): the page gives the share of them that terminated (on the cliff
walker: fell), their mean return and, for a one-dimensional observation, where the episodes that did not
terminate ended at the largest θ (on the cliff walker: the point the walker stops at, which sets the cliff
positions it falls from) and the share of the episodes there that ended below their start (on the cliff walker:
walked away from the cliff, where every step's reward, the position, is negative). With ``--policy-at s₁ s₂ …``
(a scalar observation and action), the page gives the final policy's mean action over its standard deviation at
those observations: where it is large the policy almost never samples the other sign, so a score-function
gradient cannot see what that would earn.
Both need each run's ``final_policy.pt`` and ``config.yaml``.

With ``--history FIRST LAST`` (and ``--per-theta`` and / or ``--policy-at``), the same is done for every policy a
run saved during training (``python recipes/train.py ... policy_every=k``, its ``policies/`` folder) after the
updates FIRST to LAST (``--history-every K``: those after every K-th update): per saved policy, the run's J and ψ
at that iteration, the share of the episodes at the largest θ that ended below their start, the share terminated
at each θ, and the mean action over its standard deviation at each observation. This shows what the policy did
where J fell; runs without saved policies there are listed as such.
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import sys
import warnings
from collections import Counter
from pathlib import Path

from scipy import stats

from torchrl_fpo.envs.registry import import_task_modules
from torchrl_fpo.reporting import label_variants, load_runs, run_variable
from torchrl_fpo.rollouts import final_action_ratio, final_theta_profile
from torchrl_fpo.runs import policy_file, policy_iterations

ML_COLUMNS = ("ML noise", "run's noise", "ML iteration lengthscale", "run's iteration lengthscale")

# (column label, the metrics columns that hold it: UCB's GP, FITBO's sample medians)
DIAGNOSTICS = (
    ("J error", ("J_error",)),
    ("GP noise", ("gp_noise", "fitbo_noise")),
    ("GP output scale", ("gp_outputscale", "fitbo_outputscale")),
    ("lengthscale: iteration", ("gp_ls_iteration", "fitbo_ls_iteration")),
    ("lengthscale: fingerprint", ("gp_ls_fingerprint", "fitbo_ls_fingerprint")),
    ("acquisition value", ("bo_acq_value",)),
    ("batch terminated", ("batch_terminated",)),
)


def _median_after(rows: list[dict], columns: tuple[str, ...], after: int) -> float | None:
    for col in columns:
        vals = [
            r[col] for r in rows if r.get("iteration", 0) > after and isinstance(r.get(col), float) and r[col] == r[col]
        ]
        if vals:
            return statistics.median(vals)
    return None


def _psi_columns(rows: list[dict]) -> list[str]:
    return [k for k in (rows[0] if rows else {}) if k.startswith("psi_")]


def run_diagnostics(run: dict, after: int) -> dict:
    """The diagnostics of one run (its summary and metrics rows, as :func:`load_runs` gives them)."""
    rows = run["metrics"]
    out = {"method": run["method"], "seed": run["seed"], "final_J": run.get("final_J")}
    for label, cols in DIAGNOSTICS:
        out[label] = _median_after(rows, cols, after)
    late = [r for r in rows if r.get("iteration", 0) > after]
    psi_cols = _psi_columns(rows)
    if late and psi_cols:
        counts = Counter(tuple(round(float(r[c]), 2) for c in psi_cols) for r in late)
        psi, n = counts.most_common(1)[0]
        out["modal psi"], out["modal psi share"] = list(psi), n / len(late)
    else:
        out["modal psi"], out["modal psi share"] = None, None
    fails = [
        r["bo_fit_failures"]
        for r in rows
        if isinstance(r.get("bo_fit_failures"), float) and r["bo_fit_failures"] == r["bo_fit_failures"]
    ]
    out["fit failures"] = int(sum(fails)) if fails else None
    return out


def _surrogate_of(run: dict):
    """The registered surrogate class the run's config names (``method.schedule.surrogate._target_``), found in the
    registry: nothing the run names is imported (your own surrogate: pass the module that registers it, --imports)."""
    from torchrl_fpo.bo.surrogates import surrogate_class
    from torchrl_fpo.runs import upgrade_config

    schedule = upgrade_config(run.get("config") or {}).get("method", {}).get("schedule") or {}
    target = (schedule.get("surrogate") or {}).get("_target_") if isinstance(schedule, dict) else None
    if not isinstance(target, str):
        raise ValueError(f"{run['path']}: the run's config names no surrogate (method.schedule.surrogate._target_)")
    return surrogate_class(target)


def ml_refit(run: dict, window: int) -> dict | None:
    """Medians over a BO run's windows of the ML refit's noise and iteration lengthscale and of the run's own
    at the windows' last iterations (``None`` for a run without GP data)."""

    from torchrl_fpo.bo.model import FPOInputs, fit_fpo_gp, gp_hyperparameters, make_fpo_gp
    from torchrl_fpo.runs import load_bo_data

    data = load_bo_data(run["path"])
    if data is None:
        return None
    X, Y = data["X"], data["Y"]
    layout = FPOInputs(*data["layout"])
    variable = run_variable(run["env"], run["config"])
    by_iteration = {int(r["iteration"]): r for r in run["metrics"] if isinstance(r.get("iteration"), float)}
    prefix = _surrogate_of(run).metrics_prefix  # where the run's own fit logged its noise and lengthscales
    ml_noise, ml_ls, own_noise, own_ls = [], [], [], []
    for end in range(window, X.shape[0] + 1, window):
        Xw, Yw = X[end - window : end], Y[end - window : end, None]
        model, _ = fit_fpo_gp(make_fpo_gp(Xw, Yw, layout, variable.psi_bounds))
        h = gp_hyperparameters(model, layout, variable.psi_names)
        ml_noise.append(h["gp_noise"])
        ml_ls.append(h["gp_ls_iteration"])
        row = by_iteration.get(end, {})
        for vals, col in ((own_noise, f"{prefix}_noise"), (own_ls, f"{prefix}_ls_iteration")):
            if isinstance(row.get(col), float) and row[col] == row[col]:
                vals.append(row[col])
    if not ml_noise:
        return None
    med = lambda v: statistics.median(v) if v else None  # noqa: E731
    return {
        "windows": len(ml_noise),
        "ML noise": med(ml_noise),
        "run's noise": med(own_noise),
        "ML iteration lengthscale": med(ml_ls),
        "run's iteration lengthscale": med(own_ls),
    }


def _needs_policy(run: dict, option: str, parser) -> None:
    """A run without its final policy or config stops the command, naming the run's folder."""
    for needed in ("final_policy.pt", "config.yaml"):
        if not (Path(run["path"]) / needed).is_file():
            parser.error(f"{option} needs each run's {needed}: {run['path']} has none")


def policy_history(run: dict, first: int, last: int, thetas, observations, episodes: int, every: int = 1) -> list[dict]:
    """Per policy the run saved after an update n in [first, last], n a multiple of ``every``: n, the run's J
    and ψ there, and (for ``thetas`` / ``observations`` not ``None``) :func:`final_theta_profile` /
    :func:`final_action_ratio` of that policy."""
    rows = {int(r["iteration"]): r for r in run["metrics"] if r.get("iteration") is not None}
    out = []
    for n in policy_iterations(run["path"]):
        if not first <= n <= last or n % every:
            continue
        row = rows.get(n, {})
        psi = [v for k, v in row.items() if k.startswith("psi_") and isinstance(v, float) and v == v]  # not NaN
        entry = {"iteration": n, "J": row.get("J"), "psi": psi or None}
        if thetas is not None:
            entry["per theta"] = final_theta_profile(run, thetas, episodes, file=policy_file(n))
        if observations is not None:
            entry["policy at"] = list(zip(observations, final_action_ratio(run, observations, file=policy_file(n))))
        out.append(entry)
    return out


def spearman(x: list[float], y: list[float]) -> float | None:
    """Spearman's rank correlation (scipy's, average ranks for ties); ``None`` below 3 pairs or for a constant side."""
    if len(x) < 3 or len(set(x)) < 2 or len(set(y)) < 2:
        return None
    return float(stats.spearmanr(x, y).statistic)


def _fmt(v, digits=3) -> str:
    if v is None:
        return "–"
    if isinstance(v, list):
        return "(" + ", ".join(f"{x:.2f}" for x in v) + ")"
    return f"{v:.{digits}g}" if abs(v) < 1000 else f"{v:.0f}"


def _share(v) -> str:
    return "–" if v is None else f"{v:.2f}"


def markdown(
    per_run: list[dict],
    correlations: dict,
    folder: str,
    after: int,
    command: str,
    ml_window: int | None = None,
    episodes: int | None = None,
    history: tuple[int, int, int] | None = None,
) -> str:
    labels = [label for label, _ in DIAGNOSTICS]
    lines = [
        f"# Per-seed diagnostics: `{folder}`",
        "",
        f"Generated by `{command}` from the finished runs of [`{folder}`](README.md). Each diagnostic is the "
        f"median over the iterations after {after}; *modal ψ*: the run's most frequent ψ there (to 2 decimals) and "
        "the share of those iterations that proposed it. *J error*: the J estimate's error estimate (large when "
        "J(θ) is not smooth in θ). GP columns: UCB's fitted hyperparameters, or the medians of FITBO's samples "
        "(on standardised J). *Batch terminated*: the share of the training batch's episodes that ended by "
        "termination (on the cliff walker: fell; runs from before it was recorded: –).",
        "",
        "| method | seed | final J | " + " | ".join(labels) + " | modal ψ | its share | fit failures |",
        "|---|---|---|" + "---|" * len(labels) + "---|---|---|",
    ]
    for d in per_run:
        lines.append(
            f"| {d['method']} | {d['seed']} | {_fmt(d['final_J'], 4)} | "
            + " | ".join(_fmt(d[label]) for label in labels)
            + f" | {_fmt(d['modal psi'])} | {_fmt(d['modal psi share'], 2)} | "
            + (str(d["fit failures"]) if d["fit failures"] is not None else "–")
            + " |"
        )
    lines += [
        "",
        "Spearman rank correlation of the final J with each diagnostic over a method's seeds (– below 3 seeds "
        "or where a diagnostic is absent):",
        "",
        "| method | seeds | " + " | ".join(labels) + " | modal ψ share |",
        "|---|---|" + "---|" * (len(labels) + 1),
    ]
    for method, entry in correlations.items():
        lines.append(
            f"| {method} | {entry['seeds']} | "
            + " | ".join(_fmt(entry[label], 2) for label in [*labels, "modal psi share"])
            + " |"
        )
    refits = [d for d in per_run if d.get("ml refit")]
    if ml_window and refits:
        lines += [
            "",
            f"Maximum-likelihood refit of each run's own GP data (the UCB surrogate's GP and priors) on windows "
            f"of its most recent {ml_window} points ending every {ml_window} iterations, outputs standardised on "
            "the window; medians over the windows, beside the run's own values (FITBO: its sample medians; "
            "UCB: its fit on all points) at the windows' last iterations:",
            "",
            "| method | seed | final J | windows | " + " | ".join(ML_COLUMNS) + " |",
            "|---|---|---|---|" + "---|" * len(ML_COLUMNS),
        ]
        for d in refits:
            r = d["ml refit"]
            lines.append(
                f"| {d['method']} | {d['seed']} | {_fmt(d['final_J'], 4)} | {r['windows']} | "
                + " | ".join(_fmt(r[c]) for c in ML_COLUMNS)
                + " |"
            )
    profiled = [d for d in per_run if d.get("per theta")]
    if profiled:
        thetas = [e["theta"] for e in profiled[0]["per theta"]]
        has_obs = any("final_observation" in e for e in profiled[0]["per theta"])
        lines += [
            "",
            f"The final policy (as trained, stochastic) at fixed θ, {episodes} fresh episodes at each value: the share "
            "that terminated (on the cliff walker: fell), then the mean return"
            + (
                f"; *final observation*: the mean last observation of the episodes not terminated at θ = "
                f"{thetas[-1]:g} (on the cliff walker: where the walker stops); *below start*: the share of the "
                f"episodes at θ = {thetas[-1]:g} whose last observation is below their first (on the cliff "
                "walker: walked away from the cliff)"
                if has_obs
                else ""
            )
            + ".",
            "",
            "| method | seed | final J | "
            + ("final observation | below start | " if has_obs else "")
            + " | ".join(f"terminated, θ = {t:g}" for t in thetas)
            + " | "
            + " | ".join(f"return, θ = {t:g}" for t in thetas)
            + " |",
            "|---|---|---|" + ("---|---|" if has_obs else "") + "---|" * (2 * len(thetas)),
        ]
        for d in profiled:
            prof = d["per theta"]
            lines.append(
                f"| {d['method']} | {d['seed']} | {_fmt(d['final_J'], 4)} | "
                + (
                    f"{_fmt(prof[-1].get('final_observation'), 4)} | {_share(prof[-1].get('below_start'))} | "
                    if has_obs
                    else ""
                )
                + " | ".join(f"{e['terminated']:.2f}" for e in prof)
                + " | "
                + " | ".join(f"{e['return']:.0f}" for e in prof)
                + " |"
            )
        if has_obs:
            lines += [
                "",
                "Spearman rank correlation of the final J with the final observation over a method's seeds: "
                + ", ".join(f"{m} {_fmt(c, 2)}" for m, c in _profile_correlations(profiled).items())
                + ".",
            ]
    at = [d for d in per_run if d.get("policy at")]
    if at:
        obs = [o for o, _ in at[0]["policy at"]]
        lines += [
            "",
            "The final policy's mean action over its standard deviation at fixed observations (|ratio| ≥ 3: "
            "fewer than 0.14 % of its actions there take the other sign):",
            "",
            "| method | seed | final J | " + " | ".join(f"observation {o:g}" for o in obs) + " |",
            "|---|---|---|" + "---|" * len(obs),
        ]
        for d in at:
            lines.append(
                f"| {d['method']} | {d['seed']} | {_fmt(d['final_J'], 4)} | "
                + " | ".join(f"{r:.1f}" for _, r in d["policy at"])
                + " |"
            )
    if history is not None:
        lines += _history_lines(per_run, history, episodes)
    return "\n".join(lines) + "\n"


def _history_lines(per_run: list[dict], history: tuple[int, int, int], episodes: int | None) -> list[str]:
    first, last, every = history
    lines = [
        "",
        f"## Saved policies, updates {first}–{last}" + (f", every {every} updates" if every > 1 else ""),
        "",
        "Each policy the run saved during training (`policy_every`), as above: the run's J and ψ at that "
        "iteration (ψ: the proposal that batch was drawn with)"
        + (
            f"; of {episodes} fresh episodes at each θ, the share at the largest θ that ended below their start "
            "and the share terminated at each θ"
            if episodes is not None
            else ""
        )
        + "; the mean action over its standard deviation at each observation.",
    ]
    for d in per_run:
        hist = d.get("history")
        lines += ["", f"### {d['method']}, seed {d['seed']} (final J {_fmt(d['final_J'], 4)})", ""]
        if not hist:
            lines.append(f"No policy saved after updates {first}–{last} (run with `policy_every=k` to save them).")
            continue
        thetas = [e["theta"] for e in hist[0].get("per theta", [])]
        obs = [o for o, _ in hist[0].get("policy at", [])]
        lines += [
            "| iteration | J | ψ | "
            + ("below start | " if thetas else "")
            + "".join(f"terminated, θ = {t:g} | " for t in thetas)
            + "".join(f"observation {o:g} | " for o in obs),
            "|---|---|---|" + ("---|" if thetas else "") + "---|" * (len(thetas) + len(obs)),
        ]
        for e in hist:
            prof = e.get("per theta", [])
            lines.append(
                f"| {e['iteration']} | {_fmt(e['J'], 4)} | {_fmt(e['psi'])} | "
                + (f"{_share(prof[-1].get('below_start'))} | " if prof else "")
                + "".join(f"{p['terminated']:.2f} | " for p in prof)
                + "".join(f"{r:.1f} | " for _, r in e.get("policy at", []))
            )
    return lines


def _profile_correlations(profiled: list[dict]) -> dict:
    """Per method: Spearman's correlation of the final J with the final observation at the largest θ."""
    out = {}
    for method in sorted({d["method"] for d in profiled}):
        pairs = [
            (d["final_J"], d["per theta"][-1].get("final_observation"))
            for d in profiled
            if d["method"] == method and d["final_J"] is not None
        ]
        pairs = [(a, b) for a, b in pairs if b is not None]
        out[method] = spearman([a for a, _ in pairs], [b for _, b in pairs]) if pairs else None
    return out


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", help="an experiment folder (its runs under runs/)")
    p.add_argument("--after", type=int, default=50, help="diagnostics over the iterations after this one")
    p.add_argument("--out", default=None, help="path without suffix (default <folder>/diagnostics)")
    p.add_argument(
        "--ml-refit",
        type=int,
        default=None,
        metavar="K",
        help="refit each BO run's GP data by maximum likelihood on windows of K points",
    )
    p.add_argument(
        "--per-theta",
        type=float,
        nargs="+",
        default=None,
        metavar="THETA",
        help="roll each run's final policy out at these θ values (a scalar θ)",
    )
    p.add_argument(
        "--policy-at",
        type=float,
        nargs="+",
        default=None,
        metavar="OBS",
        help="the final policy's mean action / std at these observations (scalar observation and action)",
    )
    p.add_argument("--per-theta-episodes", type=int, default=20, metavar="M", help="episodes at each θ (default 20)")
    p.add_argument(
        "--history",
        type=int,
        nargs=2,
        default=None,
        metavar=("FIRST", "LAST"),
        help="--per-theta / --policy-at also for the policies the runs saved after updates FIRST to LAST",
    )
    p.add_argument(
        "--history-every",
        type=int,
        default=1,
        metavar="K",
        help="with --history: only the policies saved after every K-th update (default 1: all)",
    )
    p.add_argument(
        "--imports",
        nargs="+",
        default=None,
        metavar="MODULE",
        help="modules to import first: where your own tasks call register_env (never read from the runs)",
    )
    args = p.parse_args(argv)
    import_task_modules(args.imports)
    if args.after < 0:
        p.error(f"--after must be >= 0, got {args.after}")
    if args.ml_refit is not None and args.ml_refit < 3:
        p.error(f"--ml-refit must be >= 3 points, got {args.ml_refit}")
    if args.per_theta_episodes < 1:
        p.error(f"--per-theta-episodes must be >= 1, got {args.per_theta_episodes}")
    if args.history is not None:
        if args.per_theta is None and args.policy_at is None:
            p.error("--history needs --per-theta and / or --policy-at (what to compute for each saved policy)")
        if not 0 <= args.history[0] <= args.history[1]:
            p.error(f"--history must be FIRST LAST with 0 <= FIRST <= LAST, got {args.history[0]} {args.history[1]}")
    if args.history_every < 1:
        p.error(f"--history-every must be >= 1, got {args.history_every}")
    folder = Path(args.folder)
    if not (folder / "runs").is_dir():
        p.error(f"folder: {folder} has no runs/ folder (an experiment folder written by recipes/sweep.py)")
    runs = label_variants(load_runs(folder / "runs"))
    if not runs:
        p.error(f"folder: {folder} holds no finished run (no summary.json under runs/)")
    empty = [
        f"{r['method']} seed {r['seed']} ({len(r['metrics'])} iterations)"
        for r in runs
        if not any(row.get("iteration", 0) > args.after for row in r["metrics"])
    ]
    if empty:
        warnings.warn(
            f"--after {args.after} leaves no iteration of {len(empty)} of {len(runs)} runs, whose "
            f"diagnostics are empty: {', '.join(empty[:5])}{' ...' if len(empty) > 5 else ''}",
            RuntimeWarning,
            stacklevel=2,
        )
    per_run = []
    for r in runs:
        d = run_diagnostics(r, args.after)
        if args.ml_refit is not None:
            d["ml refit"] = ml_refit(r, args.ml_refit)
        if args.per_theta is not None:
            _needs_policy(r, "--per-theta", p)
            d["per theta"] = final_theta_profile(r, args.per_theta, args.per_theta_episodes)
        if args.policy_at is not None:
            _needs_policy(r, "--policy-at", p)
            d["policy at"] = list(zip(args.policy_at, final_action_ratio(r, args.policy_at)))
        if args.history is not None:
            d["history"] = policy_history(
                r, *args.history, args.per_theta, args.policy_at, args.per_theta_episodes, args.history_every
            )
        per_run.append(d)
    per_run.sort(key=lambda d: (d["method"], d["seed"]))
    correlations = {}
    for method in sorted({d["method"] for d in per_run}):
        ds = [d for d in per_run if d["method"] == method and d["final_J"] is not None]
        entry = {"seeds": len(ds)}
        for label in [*(label for label, _ in DIAGNOSTICS), "modal psi share"]:
            pairs = [(d["final_J"], d[label]) for d in ds if d[label] is not None]
            entry[label] = spearman([a for a, _ in pairs], [b for _, b in pairs]) if pairs else None
        correlations[method] = entry
    command = shlex.join(["python", "recipes/diagnose.py", *(argv if argv is not None else sys.argv[1:])])
    page = markdown(
        per_run,
        correlations,
        args.folder.rstrip("/"),
        args.after,
        command,
        args.ml_refit,
        args.per_theta_episodes if args.per_theta is not None else None,
        (*args.history, args.history_every) if args.history is not None else None,
    )
    out = Path(args.out) if args.out else folder / "diagnostics"
    out.with_suffix(".md").write_text(page)
    out.with_suffix(".json").write_text(
        json.dumps({"runs": per_run, "correlations": correlations, "command": command}, indent=2)
    )
    print(page)
    return page


if __name__ == "__main__":
    main()
