"""The markdown tables of a report: quartiles per method, the statistics of the comparison, seed-for-seed
against another folder, the per-θ diagnostics."""

from __future__ import annotations

from collections import defaultdict
from typing import Iterable, Sequence

import numpy as np

from torchrl_fpo.evaluation import theta_from_tag

__all__ = [
    "quartiles",
    "results_table",
    "format_markdown",
    "statistics_markdown",
    "paired_comparison_markdown",
    "per_theta_markdown",
]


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
        table.append(
            {
                "env": env,
                "method": method,
                "seeds": len(rs),
                "q1": q1,
                "median": med,
                "q3": q3,
                "mean_action_median": quartiles([r["final_J_mean_action"] for r in rs])[1]
                if all("final_J_mean_action" in r for r in rs)
                else float("nan"),
                "iterations": sorted({r["iterations"] for r in rs}),
                "env_steps": float(np.median([r["env_steps"] for r in rs])),
                "wall_s": float(np.mean([r["wall_s"] for r in rs])),
                # the training time over every resumed segment (wall_s is the last process's only)
                "train_wall_s": float(np.mean([r["train_wall_s"] for r in rs]))
                if all("train_wall_s" in r for r in rs)
                else None,
            }
        )
    return table


def format_markdown(table: list[dict], paper: dict[str, str] | None = None) -> str:
    """A markdown table; ``paper`` maps method name to the paper's ``"Q1 / median / Q3"`` string."""
    training = bool(table) and all(row.get("train_wall_s") is not None for row in table)
    head = "| method | seeds | Q1 / median / Q3 of final J | median J of the mean action | iterations | " + (
        "training s / run |" if training else "wall s / run |"
    )
    sep = "|---|---|---|---|---|---|"
    if paper is not None:
        head += " paper (Q1 / median / Q3) |"
        sep += "---|"
    lines = [head, sep]
    for row in table:
        line = (
            f"| {row['method']} | {row['seeds']} | {row['q1']:.1f} / {row['median']:.1f} / {row['q3']:.1f} | "
            f"{row['mean_action_median']:.1f} | {','.join(map(str, row['iterations']))} | "
            f"{row['train_wall_s'] if training else row['wall_s']:.0f} |"
        )
        if paper is not None:
            line += f" {paper.get(row['method'], '–')} |"
        lines.append(line)
    return "\n".join(lines)


def statistics_markdown(comparison: dict) -> str:
    """The statistics table of :func:`~torchrl_fpo.reporting.statistics.compare_methods`' result, with what it means
    and,
    where there is a reference and another method, one sentence on what the intervals say."""
    from torchrl_fpo.reporting.statistics import CONFIDENCE, MIN_RUNS, RESAMPLES, few_seeds_caveat

    ref = comparison["reference"]
    pct = f"{CONFIDENCE:.0%}"
    head = f"| method | seeds | IQM of final J [{pct} CI] | median [{pct} CI] |"
    sep = "|---|---|---|---|"
    if ref is not None:
        head += f" P({ref} > method) [{pct} CI] |"
        sep += "---|"
    lines = [
        f"Statistics of final J over the seeds: the interquartile mean (IQM, the mean of the middle half of "
        f"the runs), the median and, against `{ref}`, the probability of improvement P({ref} > X), the chance "
        f"that a run of `{ref}` ends above a run of X (0.5: a tie); each with its {pct} percentile-bootstrap "
        f"interval ({RESAMPLES:,} resamples of each method's runs; Agarwal et al., NeurIPS 2021)."
        if ref is not None
        else f"Statistics of final J over the seeds: the interquartile mean (IQM, the mean of the middle half of the "
        f"runs) and the median, each with its {pct} percentile-bootstrap interval ({RESAMPLES:,} resamples; "
        "Agarwal et al., NeurIPS 2021).",
        "",
        head,
        sep,
    ]
    for method, row in comparison["methods"].items():
        line = f"| {method} | {row['seeds']} | {row['iqm'].format()} | {row['median'].format()} |"
        if ref is not None:
            line += f" {row['improvement'].format(2)} |" if "improvement" in row else " – |"
        lines.append(line)
    verdict = comparison.get("verdict")
    if verdict is not None:
        others = [m for m in comparison["methods"] if m != ref and not m.startswith("fpo")]
        what = {
            "supported": "every interval of P lies above 0.5",
            "contradicted": "some interval of P lies below 0.5: "
            + ", ".join(f"`{m}`" for m in others if comparison["methods"][m]["improvement"].high < 0.5)
            + " ends higher",
            "undecided": "some interval of P reaches 0.5 or below: "
            + ", ".join(f"`{m}`" for m in others if comparison["methods"][m]["improvement"].low <= 0.5),
            "too few runs": f"fewer than {MIN_RUNS} runs of "
            + ", ".join(f"`{m}`" for m in [ref, *others] if comparison["methods"][m]["seeds"] < MIN_RUNS)
            + ": no interval to read yet",
        }[verdict]
        caveat = few_seeds_caveat({m: comparison["methods"][m]["seeds"] for m in [ref, *others]})
        said = "not yet decided" if verdict == "too few runs" else verdict
        lines += [
            "",
            f"That `{ref}` beats every baseline here (every method but FPO's) is **{said}** at these "
            f"seeds ({what})" + (f"; but {caveat}." if caveat and verdict != "too few runs" else "."),
        ]
    return "\n".join(lines)


def paired_comparison_markdown(
    runs: Iterable[dict], reference: Iterable[dict], name: str, reference_name: str, key: str = "final_J"
) -> str:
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
    lines = [
        f"| method | seeds | {name}: median | {reference_name}: median | median of the differences | "
        f"per seed ({name} / {reference_name}) |",
        "|---|---|---|---|---|---|",
    ]
    for method in sorted({m for m, _ in shared}):
        seeds = [s for m, s in shared if m == method]
        x = np.array([a[(method, s)][key] for s in seeds], dtype=float)
        y = np.array([b[(method, s)][key] for s in seeds], dtype=float)
        pairs = "; ".join(f"{s}: {u:.1f} / {v:.1f}" for s, u, v in zip(seeds, x, y))
        lines.append(
            f"| {method} | {len(seeds)} | {np.median(x):.1f} | {np.median(y):.1f} | {np.median(x - y):+.1f} | {pairs} |"
        )
    methods = {m for m, _ in shared}
    alone = [(m, s, name) for m, s in sorted(set(a) - set(b)) if m in methods] + [
        (m, s, reference_name) for m, s in sorted(set(b) - set(a)) if m in methods
    ]
    notes = []
    if alone:
        notes.append("Seeds in one set only: " + "; ".join(f"{m} seed {s} ({w})" for m, s, w in alone) + ".")
    for label, rs in ((name, a), (reference_name, b)):
        only = sorted({m for m, _ in rs} - methods)
        if only:
            notes.append(f"Methods only in {label}: {', '.join(only)}.")
    return "\n".join(lines + ([""] + notes if notes else []))


_PER_THETA = (
    ("R", "return"),
    ("len", "episode length"),
    ("v", "forward velocity"),
    ("events", "rare-event steps per episode"),
)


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
    tags = {k[len("final_R_theta_") :] for r in runs for k in r if k.startswith("final_R_theta_")}
    if not tags:
        return ""
    cols = [
        (f"final_{short}_theta_{t}", f"{name} at θ = {_theta_label(theta_from_tag(t))}")
        for t in sorted(tags, key=theta_from_tag)
        for short, name in _PER_THETA
        if any(f"final_{short}_theta_{t}" in r for r in runs)
    ]
    lines = ["| method | seeds | " + " | ".join(label for _, label in cols) + " |", "|---|---|" + "---|" * len(cols)]
    for method, rs in sorted(groups.items()):
        cells = []
        for key, _ in cols:
            vals = [r[key] for r in rs if key in r]
            cells.append(
                f"{float(np.median(vals)):.1f}" + ("" if len(vals) == len(rs) else f" ({len(vals)} runs)")
                if vals
                else "–"
            )
        lines.append(f"| {method} | {len(rs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
