"""The generated page of an experiment folder: its tables and plots from the run folders, the rows included
from or compared with other folders, and the README that holds them."""

from __future__ import annotations

import json
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Mapping, Sequence

from torchrl_fpo.envs import make_base_env
from torchrl_fpo.envs.registry import check_registered
from torchrl_fpo.evaluation import close_env_if_started
from torchrl_fpo.reporting.paper import PAPER
from torchrl_fpo.reporting.plots import plot_learning_curves, plot_psi_mean, plot_velocity_histograms
from torchrl_fpo.reporting.runs import label_variants, load_runs, unfinished_runs
from torchrl_fpo.reporting.statistics import compare_methods
from torchrl_fpo.reporting.tables import (
    format_markdown,
    paired_comparison_markdown,
    per_theta_markdown,
    results_table,
    statistics_markdown,
)
from torchrl_fpo.variables import BetaVariable

__all__ = [
    "write_report",
    "experiment_readme",
    "provenance_lines",
    "learning_curve_groups",
    "compared_folders",
    "included_runs",
    "pooled_rows",
    "run_variable",
    "plot_psi_schedule",
]


PSI_SMOOTH = 10  # iterations averaged per point of the ψ plot


VELOCITY_CAPTION = (
    "The velocity histograms are simulated from each run's `final_policy.pt` when this page is "
    "generated, from fixed seeds: on another kind of CPU their episodes differ in the last bits, and "
    "the histograms a little."
)


def trained_mujoco_releases(runs: list[dict]) -> list[str]:
    """The MuJoCo releases the runs' provenance names (sorted; runs that name none are left out)."""
    return sorted({str(r.get("provenance", {}).get("versions", {}).get("mujoco")) for r in runs} - {"None"})


def velocity_caption(runs: list[dict], simulated_with: str) -> str:
    """:data:`VELOCITY_CAPTION` with the MuJoCo release the histograms were simulated with, and, where the runs
    name other releases, that they were trained with those (a release steps a policy to other last bits)."""
    trained = trained_mujoco_releases(runs)
    text = VELOCITY_CAPTION[:-1] + f" (simulated with mujoco {simulated_with})."
    if any(v != simulated_with for v in trained):
        text += (
            f" The runs were trained with mujoco {', '.join(trained)}: these are their final policies' episodes "
            f"under {simulated_with}, whose physics differs from their training's in the last bits."
        )
    return text


# The velocity histograms of the final policies (the paper's appendix): at the common θ (no early end),
# with the velocities that matter marked (HalfCheetah: the rare target 4 ± 0.5; Ant: the fragile threshold 2).
VELOCITY_MARKS = {"half_cheetah_sre": (2.0, (3.5, 4.0, 4.5)), "ant_sre": (0.0, (2.0,))}


def run_variable(env: str, config: dict):
    """The θ variable of a run of task ``env`` with saved config ``config`` (its env options without the row
    layout: one row, built and closed). A task of the user's own must be registered first (``--imports``): nothing
    named in the run's config is imported."""
    check_registered(env, f"the runs of {env!r}", config.get("imports") or ())
    options = {
        k: v
        for k, v in config.get("env", {}).get("options", {}).items()
        if k not in ("num_workers", "num_threads", "num_processes")
    }
    base, variable = make_base_env(env, 1, **options)
    close_env_if_started(base)
    return variable


def plot_psi_schedule(env: str, runs: list[dict], path: Path) -> None:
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
    plot_psi_mean(
        runs,
        path,
        mean,
        prior,
        title=f"{env}: ψ schedule\n{PSI_SMOOTH}-iteration moving average, median and quartiles over seeds",
        label=label,
        smooth=PSI_SMOOTH,
    )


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
            raise ValueError(
                f"{path}: the line {line!r} pools fewer than two methods (expected '<label> <method> <method> ...')"
            )
        if label in present:
            raise ValueError(f"{path}: the label {label!r} is a method of this table; choose another")
        absent = sorted(set(methods) - present)
        if absent:
            raise ValueError(f"{path}: no finished run of {absent} here to pool (methods here: {sorted(present)})")
        rows += results_table([{**r, "method": label} for r in runs if r["method"] in methods])
        pools.append((label, methods))
    return rows, pools


def write_report(
    out: Path, env: str, *, title: str | None = None, runs_root: Path | None = None, sweep_wall_s: float | None = None
) -> str:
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
        md += (
            f"\n\nThe rows of {', '.join(f'`{m}`' for m in methods)} are the runs of [`{folder}`]({folder}/README.md) "
            "(its page gives their command and provenance)."
        )
    pooled, pools = pooled_rows(out, runs)
    if pooled:
        md += (
            "\n\nPooled rows, each over the runs of several methods together:\n\n"
            + format_markdown(pooled)
            + "\n\n"
            + "\n".join(f"- `{label}`: {', '.join(f'`{m}`' for m in methods)}" for label, methods in pools)
        )
    per_theta = per_theta_markdown(runs)  # discrete θ: the final return, episode length, velocity per θ value
    if per_theta:
        md += "\n\nMedian over seeds of the final policy's per-θ diagnostics:\n\n" + per_theta
    for folder in compared_folders(out):
        other = label_variants([r for r in load_runs(out / folder) if r["env"] == env])
        cmp_md = paired_comparison_markdown(runs, other, "this folder", f"`{folder}`")
        if cmp_md:
            md += (
                f"\n\nFinal J seed for seed against the runs of [`{folder}`]({folder}/README.md) (its page gives "
                f"their settings and provenance):\n\n" + cmp_md
            )
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(md + "\n")
    statistics = (
        None
        if comparison is None
        else {
            "reference": comparison["reference"],
            "verdict": comparison["verdict"],
            "methods": {
                m: {k: (v.as_dict() if hasattr(v, "as_dict") else v) for k, v in row.items()}
                for m, row in comparison["methods"].items()
            },
        }
    )
    (out / "results.json").write_text(
        json.dumps(
            {
                "table": table,
                "statistics": statistics,
                "pooled": pooled,
                "sweep_wall_s": sweep_wall_s,
                "runs": [{k: v for k, v in r.items() if k not in ("metrics", "config")} for r in runs],
            },
            indent=2,
        )
    )
    curve_runs, grid_runs = learning_curve_groups(runs)
    plot_learning_curves(curve_runs, out / "learning_curves.png", title=f"{env}: median and quartiles over seeds")
    if grid_runs:
        plot_learning_curves(
            grid_runs,
            out / "learning_curves_fixed.png",
            title=f"{env}: the Fixed(x) grid against FPO, median and quartiles over seeds",
        )
    else:
        (out / "learning_curves_fixed.png").unlink(missing_ok=True)  # a plot of runs no longer in the folder
    plot_psi_schedule(env, runs, out / "psi_mean.png")
    captions = {"velocities.png": VELOCITY_CAPTION}
    if env in VELOCITY_MARKS and runs and all((Path(r["path"]) / "final_policy.pt").exists() for r in runs):
        import mujoco

        captions["velocities.png"] = velocity_caption(runs, mujoco.__version__)
        if any(v != mujoco.__version__ for v in trained_mujoco_releases(runs)):
            warnings.warn(
                f"{out}: the velocity histograms are simulated with mujoco {mujoco.__version__}, but the runs name "
                "other releases (regenerate the page under the runs' release to draw their own physics)",
                stacklevel=2,
            )
        theta, marks = VELOCITY_MARKS[env]
        plot_velocity_histograms(
            runs, out / "velocities.png", theta, marks=marks, title=f"{env}: forward velocity of the final policies"
        )
    commands = (out / "command.txt").read_text().splitlines() if (out / "command.txt").exists() else []
    title = title or f"{env}: " + ", ".join(sorted({r["method"] for r in runs}))
    (out / "README.md").write_text(
        experiment_readme(
            title,
            runs,
            md,
            commands,
            unfinished_runs(runs_root),
            images=[
                p
                for p in ("learning_curves.png", "learning_curves_fixed.png", "psi_mean.png", "velocities.png")
                if (out / p).exists()
            ],
            about=(out / "about.md").read_text() if (out / "about.md").exists() else "",
            captions=captions,
        )
    )
    return md


def provenance_lines(runs: list[dict]) -> list[str]:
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
    lines = [
        "Commits the runs were started at (runs): "
        + ", ".join(f"`{c}` ({n})" for c, n in sorted(commits.items()))
        + (f"; {dirty} from a tree with uncommitted changes." if dirty else ".")
    ]
    if versions:
        lines.append(f"Stack (first run): {versions}; Python {first.get('python', '?')}; CPU {first.get('cpu', '?')}.")
    if runs:
        lines.append(
            "CPUs the runs ran on (runs): "
            + ", ".join(f"{c} ({n})" for c, n in sorted(cpus.items()))
            + ". A seed repeats its run bit for bit on a CPU of the same kind (vendor and vector "
            "kernels); on another kind the last bits of the arithmetic differ and the run drifts away from "
            "the recorded one."
        )
    lines.append(
        "Each run's `summary.json` holds its full provenance, `resume_log.jsonl` the commits it was resumed at."
    )
    return lines


def experiment_readme(
    title: str,
    runs: list[dict],
    table_md: str,
    commands: list[str],
    unfinished: list[dict],
    images: Sequence[str] = (),
    about: str = "",
    captions: Mapping[str, str] | None = None,
) -> str:
    """The generated page of an experiment folder: what ran (budgets), how (the commands), the table(s),
    the plots (``captions``: a line under an image, by its name), what is unfinished, and the runs' provenance.
    Every number comes from the run folders."""
    budgets = sorted({(r["iterations"], r["config"].get("batch_size")) for r in runs if "config" in r})
    seeds = defaultdict(list)
    for r in runs:
        seeds[r["method"]].append(r["seed"])
    lines = [
        f"# {title}",
        "",
        "*Generated by `recipes/sweep.py` from the run folders under `runs/` (and `about.md`); do not edit.*",
        "",
    ]
    if about.strip():
        lines += [about.strip(), ""]
    if budgets:
        lines.append(
            "Budget: "
            + "; ".join(f"{it} iterations × {bs:,} steps" if bs else f"{it} iterations" for it, bs in budgets)
            + "."
        )
        lines.append("")
    lines += [
        "Final J is the policy as trained (stochastic) under p(θ), Q1 / median / Q3 over seeds; the mean "
        "action is the same policy without exploration noise.",
        "",
        table_md,
        "",
    ]
    lines += ["Seeds per method: " + "; ".join(f"{m} {sorted(s)}" for m, s in sorted(seeds.items())) + ".", ""]
    if unfinished:
        lines += ["**Unfinished runs** (not in the table):", ""]
        lines += [
            f"- {u['method']} seed {u['seed']}: {u['iterations_done']} of {u['iterations']} iterations"
            for u in unfinished
        ]
        lines.append("")
    for img in images:
        lines += [f"![{img}]({img})", ""]
        if captions and img in captions:
            lines += [captions[img], ""]
    if commands:
        lines += [
            "Commands (rerunning one skips finished runs and resumes unfinished ones):",
            "",
            "```bash",
            *commands,
            "```",
            "",
        ]
    lines += provenance_lines(runs) + [""]
    return "\n".join(lines)
