"""The report of a folder of runs: the quartile table, per-θ diagnostics, plots and a README, for one task.

    python recipes/report.py multirun/2026-12-16_10-00-00 --env cliff_walker
    python recipes/report.py experiments/cliff_walker --title "Cliff walker"

Reads every run folder under ``root`` (any folder with ``summary.json``: the layout
``recipes/sweep.py`` writes, a Hydra multirun's ``runs/<method>/seed<k>/...``, or any other), keeps
those of ``--env`` (needed when the folder holds several tasks), and writes into ``--out``
(default: ``root``) ``table.md``, ``results.json``, ``learning_curves.png``, ``psi_mean.png``
(and ``velocities.png`` for the MuJoCo SRE tasks; ``learning_curves_fixed.png``, the Fixed(x) runs with the FPO
runs, where Fixed(x) runs sit beside other methods) and ``README.md``, which includes an
``about.md`` of ``--out`` and the commands of its ``command.txt``; a ``compare.txt`` there (other
folders, relative to ``--out``, one per line) adds a seed-for-seed table against each, and an
``include.txt`` (lines ``<folder> <method> ...``, the folder relative to ``--out``) adds those methods' runs
of that folder to the table and plots as rows of their own, the page naming where they come from; a ``pool.txt`` (lines
``<label> <method> <method> ...``) adds a row per line over those methods' runs together. Unfinished runs (a
``metrics.csv`` but no ``summary.json``) are listed as such.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "recipes"))

from torchrl_fpo.envs import make_base_env  # noqa: E402
from torchrl_fpo.envs.registry import check_registered, import_task_modules  # noqa: E402
from torchrl_fpo.evaluation import close_env_if_started  # noqa: E402
from torchrl_fpo.reporting import (  # noqa: E402
    experiment_readme, format_markdown, label_variants, load_runs, paired_comparison_markdown, per_theta_markdown,
    plot_learning_curves, plot_psi_mean,
    plot_velocity_histograms, results_table, statistics_markdown, unfinished_runs,
)
from torchrl_fpo.statistics import compare_methods  # noqa: E402
from torchrl_fpo.variables import BetaVariable  # noqa: E402

__all__ = ["write_report", "learning_curve_groups", "compared_folders", "included_runs", "pooled_rows", "run_variable",
           "PAPER"]

PAPER_CLIFF = {  # the paper's Table 2: Q1 / median / Q3 over 10 seeds
    "fpo_ucb_s": "427.1 / 441.5 / 450.0", "fpo_ucb_a": "335.2 / 432.6 / 440.4",
    "fpo_fitbo_s": "428.1 / 443.6 / 453.1", "fpo_fitbo_a": "372.2 / 438.2 / 451.5",
    "naive": "−1478.7 / −135.5 / 243", "epopt": "−44.4 / 282.1 / 354.4", "random": "345.8 / 358.9 / 373.4",
    "aloq": "33.5 / 57.2 / 77.2",
}
# The MuJoCo columns used the paper's own reward constants, which it does not give: only the ordering compares.
PAPER_CHEETAH = {
    "fpo_ucb_s": "3913.7 / 5464.0 / 5905.5", "fpo_ucb_a": "4435.6 / 5231.8 / 5897.6",
    "fpo_fitbo_s": "2973.9 / 3187.2 / 3923.7", "fpo_fitbo_a": "3686.2 / 4091.1 / 7247.3",
    "naive": "1059.9 / 1071.1 / 1086.0", "epopt": "803.6 / 4066.0 / 4421.0", "random": "1722.3 / 2132.6 / 2645.5",
    "enum": "2442.8 / 2796.0 / 3428.4", "offer": "1093.9 / 1097.4 / 1111.2",
}
PAPER_ANT = {
    "fpo_ucb_s": "490.6 / 674.2 / 713.3", "fpo_ucb_a": "408.1 / 519.4 / 629.7",
    "fpo_fitbo_s": "626.8 / 704.2 / 770.0", "fpo_fitbo_a": "455.7 / 533.1 / 707.0",
    "naive": "−1746.9 / −1669.4 / −1585.2", "epopt": "−1732.3 / −1606.6 / −1454.5", "random": "460.3 / 575.6 / 640.4",
    "enum": "255.7 / 273.4 / 285.6",
}
# The paper's FITBO is FITBO's own, with the linearised likelihood: its numbers stand beside both of ours.
for _paper in (PAPER_CLIFF, PAPER_CHEETAH, PAPER_ANT):
    _paper.update({f"{m}_linearised": _paper[m] for m in ("fpo_fitbo_s", "fpo_fitbo_a")})
PAPER = {"cliff_walker": PAPER_CLIFF, "half_cheetah_sre": PAPER_CHEETAH, "ant_sre": PAPER_ANT}


PSI_SMOOTH = 10  # iterations averaged per point of the ψ plot
VELOCITY_CAPTION = ("The velocity histograms are simulated from each run's `final_policy.pt` when this page is "
                    "generated, from fixed seeds: on another kind of CPU their episodes differ in the last bits, and "
                    "the histograms a little.")
# The velocity histograms of the final policies (the paper's appendix): at the common θ (no early end),
# with the velocities that matter marked (HalfCheetah: the rare target 4 ± 0.5; Ant: the fragile threshold 2).
VELOCITY_MARKS = {"half_cheetah_sre": (2.0, (3.5, 4.0, 4.5)), "ant_sre": (0.0, (2.0,))}


def run_variable(env: str, config: dict):
    """The θ variable of a run of task ``env`` with saved config ``config`` (its env options without the row
    layout: one row, built and closed). A task of the user's own must be registered first (``--imports``): nothing
    named in the run's config is imported."""
    check_registered(env, f"the runs of {env!r}", config.get("imports") or ())
    options = {k: v for k, v in config.get("env", {}).get("options", {}).items()
               if k not in ("num_workers", "num_threads", "num_processes")}
    base, variable = make_base_env(env, 1, **options)
    close_env_if_started(base)
    return variable


def _plot_psi(env: str, runs: list[dict], path: Path) -> None:
    """The mean of q_ψ per iteration (the paper's Fig. 2c / 3c / 4c) against the mean of p(θ)."""
    variable = run_variable(env, runs[0]["config"] if runs else {})
    names = variable.psi_names
    if variable.theta_dim != 1 or not (variable.is_discrete or isinstance(variable, BetaVariable)):
        return  # the plot shows one number per ψ: q(rare value) or the Beta's mean
    runs = [r for r in runs if r["metrics"] and all(n in r["metrics"][0] for n in names)]  # ALOQ has no ψ
    if not runs:
        return
    if variable.is_discrete:
        if len(names) != 1:
            return
        mean = lambda row: row[names[0]]  # noqa: E731  (q(rare value))
        prior, label = float(variable.true_psi[0]), f"q_ψ({names[0][5:]})"
    else:
        mean = lambda row: row[names[0]] / (row[names[0]] + row[names[1]])  # noqa: E731  (Beta mean)
        prior, label = float(variable.prior.mean), "mean of q_ψ (Beta(ψ₁, ψ₂))"
    plot_psi_mean(runs, path, mean, prior, title=f"{env}: ψ schedule\n{PSI_SMOOTH}-iteration moving average, "
                  "median and quartiles over seeds", label=label, smooth=PSI_SMOOTH)


def _schedule_target(run: dict) -> str:
    """The ``_target_`` of the run's ``method.schedule`` ("" where it has none, e.g. ALOQ's loop)."""
    method = (run.get("config") or {}).get("method")
    schedule = method.get("schedule") if isinstance(method, dict) else None
    return schedule.get("_target_", "") if isinstance(schedule, dict) else ""


def learning_curve_groups(runs: list[dict]) -> tuple[list[dict], list[dict]]:
    """The runs of the main learning-curve plot and of the Fixed(x) grid's plot (the paper's Figure 5).

    A folder with Fixed(x) runs beside other methods draws the grid apart, with the FPO runs
    (a ``BOSchedule``) beside it, so neither plot has a dozen curves; the main plot keeps every
    other method. Otherwise the second list is empty and the main plot has every run."""
    targets = [_schedule_target(r) for r in runs]
    fixed = [r for r, t in zip(runs, targets) if t.endswith(".FixedSchedule")]
    rest = [r for r, t in zip(runs, targets) if not t.endswith(".FixedSchedule")]
    if not fixed or not rest:
        return runs, []
    return rest, fixed + [r for r, t in zip(runs, targets) if t.endswith(".BOSchedule")]


def compared_folders(out: Path) -> list[str]:
    """The folders ``out/compare.txt`` names (one per line, relative to ``out``), whose runs the report sets beside
    this folder's seed for seed."""
    path = Path(out) / "compare.txt"
    if not path.exists():
        return []
    folders = [line.strip() for line in path.read_text().splitlines() if line.strip()]
    for f in folders:
        if not (Path(out) / f).is_dir():
            raise ValueError(f"{path} names {f!r}, which is not a folder (relative to {out})")
    return folders


def _name_and_methods(path: Path) -> list[tuple[str, str, list[str]]]:
    """The non-blank lines ``<name> <method> ...`` of ``path`` (none if it does not exist) as ``(line, name,
    methods)``: the format of a folder's ``include.txt`` and ``pool.txt``."""
    if not path.exists():
        return []
    return [(line, parts[0], parts[1:]) for line in path.read_text().splitlines() if (parts := line.split())]


def included_runs(out: Path, env: str) -> tuple[list[dict], list[tuple[str, list[str]]]]:
    """The runs ``out/include.txt`` names (lines ``<folder> <method> ...``, the folder relative to ``out``) and
    the ``(folder, methods)`` pairs, for the page to say where those rows come from."""
    path = Path(out) / "include.txt"
    runs, sources = [], []
    for line, folder, methods in _name_and_methods(path):
        if not methods:
            raise ValueError(f"{path}: the line {line!r} names no method (expected '<folder> <method> ...')")
        if not (Path(out) / folder / "runs").is_dir():
            raise ValueError(f"{path} names {folder!r}, which is not an experiment folder (relative to {out})")
        found = [r for r in load_runs(Path(out) / folder / "runs") if r["env"] == env and r["method"] in methods]
        absent = sorted(set(methods) - {r["method"] for r in found})
        if absent:
            raise ValueError(f"{path}: {folder!r} holds no finished {env} run of {absent}")
        runs += found
        sources.append((folder, methods))
    return runs, sources


def pooled_rows(out: Path, runs: list[dict]) -> tuple[list[dict], list[tuple[str, list[str]]]]:
    """The rows ``out/pool.txt`` asks for (lines ``<label> <method> <method> ...``): each the quartile row of the
    named methods' runs together, under the label; and the ``(label, methods)`` pairs.

    Raises:
        ValueError: for a line with fewer than two methods, a label that is a method of the table, or a method
            without runs here.
    """
    path = Path(out) / "pool.txt"
    present = {r["method"] for r in runs}
    rows, pools = [], []
    for line, label, methods in _name_and_methods(path):
        if len(methods) < 2:
            raise ValueError(f"{path}: the line {line!r} pools fewer than two methods (expected '<label> <method> "
                             "<method> ...')")
        if label in present:
            raise ValueError(f"{path}: the label {label!r} is a method of this table; choose another")
        absent = sorted(set(methods) - present)
        if absent:
            raise ValueError(f"{path}: no finished run of {absent} here to pool (methods here: {sorted(present)})")
        rows += results_table([{**r, "method": label} for r in runs if r["method"] in methods])
        pools.append((label, methods))
    return rows, pools


def write_report(out: Path, env: str, *, title: str | None = None, runs_root: Path | None = None,
                 sweep_wall_s: float | None = None) -> str:
    """Writes the report of the runs of ``env`` under ``runs_root`` (default ``out``) into ``out``; returns the table.

    A ``compare.txt`` in ``out`` (folders relative to ``out``, one per line) adds, for each, a seed-for-seed
    table of the methods both folders hold (:func:`~torchrl_fpo.reporting.paired_comparison_markdown`)."""
    out, runs_root = Path(out), Path(runs_root if runs_root is not None else out)
    extra, sources = included_runs(out, env)
    own = [r for r in load_runs(runs_root) if r["env"] == env]
    clash = sorted({r["method"] for r in own} & {r["method"] for r in extra})
    if clash:
        raise ValueError(f"{out / 'include.txt'} includes methods this folder has runs of too: {clash}")
    runs = label_variants(own + extra)  # settings apart, never pooled
    table = results_table(runs)
    md = format_markdown(table, PAPER.get(env))
    finals: dict[str, list[float]] = {}
    for r in runs:
        finals.setdefault(r["method"], []).append(r["final_J"])
    comparison = compare_methods(finals) if finals else None
    if comparison is not None:
        md += "\n\n" + statistics_markdown(comparison)
    for folder, methods in sources:
        md += (f"\n\nThe rows of {', '.join(f'`{m}`' for m in methods)} are the runs of [`{folder}`]({folder}/README.md) "
               "(its page gives their command and provenance).")
    pooled, pools = pooled_rows(out, runs)
    if pooled:
        md += ("\n\nPooled rows, each over the runs of several methods together:\n\n" + format_markdown(pooled) + "\n\n"
               + "\n".join(f"- `{label}`: {', '.join(f'`{m}`' for m in methods)}" for label, methods in pools))
    per_theta = per_theta_markdown(runs)  # discrete θ: the final return, episode length, velocity per θ value
    if per_theta:
        md += "\n\nMedian over seeds of the final policy's per-θ diagnostics:\n\n" + per_theta
    for folder in compared_folders(out):
        other = label_variants([r for r in load_runs(out / folder) if r["env"] == env])
        cmp_md = paired_comparison_markdown(runs, other, "this folder", f"`{folder}`")
        if cmp_md:
            md += (f"\n\nFinal J seed for seed against the runs of [`{folder}`]({folder}/README.md) (its page gives "
                   f"their settings and provenance):\n\n" + cmp_md)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(md + "\n")
    statistics = None if comparison is None else {
        "reference": comparison["reference"], "verdict": comparison["verdict"],
        "methods": {m: {k: (v.as_dict() if hasattr(v, "as_dict") else v) for k, v in row.items()}
                    for m, row in comparison["methods"].items()}}
    (out / "results.json").write_text(json.dumps({"table": table, "statistics": statistics, "pooled": pooled,
                                                  "sweep_wall_s": sweep_wall_s,
                                                  "runs": [{k: v for k, v in r.items() if k not in ("metrics", "config")}
                                                           for r in runs]}, indent=2))
    curve_runs, grid_runs = learning_curve_groups(runs)
    plot_learning_curves(curve_runs, out / "learning_curves.png", title=f"{env}: median and quartiles over seeds")
    if grid_runs:
        plot_learning_curves(grid_runs, out / "learning_curves_fixed.png",
                             title=f"{env}: the Fixed(x) grid against FPO, median and quartiles over seeds")
    else:
        (out / "learning_curves_fixed.png").unlink(missing_ok=True)  # a plot of runs no longer in the folder
    _plot_psi(env, runs, out / "psi_mean.png")
    if env in VELOCITY_MARKS and runs and all((Path(r["path"]) / "final_policy.pt").exists() for r in runs):
        theta, marks = VELOCITY_MARKS[env]
        plot_velocity_histograms(runs, out / "velocities.png", theta, marks=marks,
                                 title=f"{env}: forward velocity of the final policies")
    commands = (out / "command.txt").read_text().splitlines() if (out / "command.txt").exists() else []
    title = title or f"{env}: " + ", ".join(sorted({r["method"] for r in runs}))
    (out / "README.md").write_text(experiment_readme(
        title, runs, md, commands, unfinished_runs(runs_root),
        images=[p for p in ("learning_curves.png", "learning_curves_fixed.png", "psi_mean.png", "velocities.png")
                if (out / p).exists()],
        about=(out / "about.md").read_text() if (out / "about.md").exists() else "",
        captions={"velocities.png": VELOCITY_CAPTION}))
    return md


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", help="a folder of runs (searched recursively for summary.json)")
    p.add_argument("--env", default=None, help="the task to report (default: the only one under root)")
    p.add_argument("--out", default=None, help="where the report goes (default: root)")
    p.add_argument("--title", default=None, help="the README's heading")
    p.add_argument("--imports", nargs="+", default=None, metavar="MODULE",
                   help="modules to import first: where your own tasks call register_env (never read from the runs)")
    args = p.parse_args(argv)
    import_task_modules(args.imports)
    root = Path(args.root)
    if not root.is_dir():
        p.error(f"root must be a folder of runs, got {str(root)!r}")
    envs = sorted({r["env"] for r in load_runs(root)})
    if not envs:
        p.error(f"no finished run (summary.json) under {str(root)!r}")
    env = args.env
    if env is None:
        if len(envs) > 1:
            p.error(f"{str(root)!r} holds runs of several tasks {envs}: pass --env")
        env = envs[0]
    elif env not in envs:
        p.error(f"--env must be one of the tasks under {str(root)!r}: {envs}, got {env!r}")
    md = write_report(Path(args.out) if args.out else root, env, title=args.title, runs_root=root)
    print(md)
    return md


if __name__ == "__main__":
    main()
