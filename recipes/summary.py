"""The summary page of the experiments: per task, each method's final J (IQM and median with 95 % bootstrap
intervals, seeds, budget) beside the paper's median, P(FPO-UCB(S) > X) with its interval, and one sentence, read
from the intervals, on whether "FPO beats every baseline" is supported, contradicted or undecided there.

    python recipes/summary.py --out experiments/README.md \
        --task "Cliff walker=experiments/cliff_walker_paper" \
        --task "HalfCheetah SRE=experiments/half_cheetah_sre_trpo" --task "Ant SRE=experiments/ant_sre_trpo"

Every number is computed from the run folders (``<folder>/runs/*/seed*/summary.json``); an ``about.md`` beside
``--out`` is put at the top of the page.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

from torchrl_fpo.reporting import PAPER, label_variants, load_runs, unfinished_runs
from torchrl_fpo.reporting.statistics import FEW_SEEDS, MIN_RUNS, compare_methods, few_seeds_caveat

ROOT = Path(__file__).resolve().parents[1]

SENTENCE = {
    "supported": "every interval of P(FPO-UCB(S) > X) lies above 0.5: **FPO beats every baseline** here, at this "
    "budget and seed count",
    "contradicted": "some interval of P(FPO-UCB(S) > X) lies below 0.5: that FPO beats every baseline is "
    "**contradicted** here, at this budget and seed count",
    "undecided": "some interval of P(FPO-UCB(S) > X) reaches 0.5: whether FPO beats every baseline is "
    "**undecided** here, at this budget and seed count",
    "too few runs": f"fewer than {MIN_RUNS} runs of FPO-UCB(S) or of a baseline: whether FPO beats every baseline is "
    "**not yet decided** here (no interval to read at this seed count)",
}


def task_section(label: str, folder: Path, out: Path) -> tuple[list[str], dict]:
    """The lines of one task's table and its sentence; and the comparison behind them."""
    runs = label_variants(load_runs(folder / "runs"))
    if not runs:
        raise ValueError(f"--task {label}={folder}: no finished run under {folder / 'runs'}")
    envs = sorted({r["env"] for r in runs})
    if len(envs) != 1:
        raise ValueError(f"--task {label}={folder}: the folder holds runs of several tasks {envs}")
    finals: dict[str, list[float]] = {}
    for r in runs:
        finals.setdefault(r["method"], []).append(r["final_J"])
    comparison = compare_methods(finals, reference="fpo_ucb_s" if "fpo_ucb_s" in finals else None)
    budgets = sorted({(r["iterations"], r.get("config", {}).get("batch_size")) for r in runs})
    budget = "; ".join(f"{it} × {bs:,}" if bs else f"{it}" for it, bs in budgets)
    paper = PAPER.get(envs[0], {})
    link = os.path.relpath(folder / "README.md", out.parent)
    name = os.path.relpath(folder, ROOT) if folder.is_relative_to(ROOT) else str(folder)
    lines = [
        f"## {label}",
        "",
        f"[`{name}`]({link}): {envs[0]}, budget {budget} (iterations × steps per batch).",
        "",
        "| method | seeds | IQM of final J [95% CI] | median [95% CI] | P(fpo_ucb_s > X) [95% CI] | paper's median |",
        "|---|---|---|---|---|---|",
    ]
    for method, row in comparison["methods"].items():
        improvement = row["improvement"].format(2) if "improvement" in row else "–"
        paper_median = paper[method].split(" / ")[1] if method in paper else "–"
        lines.append(
            f"| {method} | {row['seeds']} | {row['iqm'].format()} | {row['median'].format()} | "
            f"{improvement} | {paper_median} |"
        )
    verdict = comparison["verdict"]
    lines.append("")
    if verdict is None:
        lines.append("No FPO-UCB(S) run and baseline to compare here.")
    else:
        others = [m for m in comparison["methods"] if m != "fpo_ucb_s" and not m.startswith("fpo")]
        caveat = few_seeds_caveat({m: comparison["methods"][m]["seeds"] for m in ["fpo_ucb_s", *others]})
        lines.append(
            f"{SENTENCE[verdict][0].upper()}{SENTENCE[verdict][1:]}"
            + (f"; but {caveat}." if caveat and verdict != "too few runs" else ".")
        )
    unfinished = unfinished_runs(folder / "runs")
    if unfinished:
        lines += [
            "",
            "Unfinished runs (not in the table): "
            + ", ".join(
                f"{u['method']} seed {u['seed']} ({u['iterations_done']} of {u['iterations']})" for u in unfinished
            )
            + ".",
        ]
    return lines + [""], comparison


README_START, README_END = "<!-- experiments summary: start -->", "<!-- experiments summary: end -->"


def headline_rows(tasks: list[tuple[str, dict]], page: str) -> str:
    """Per task, FPO-UCB(S) beside its strongest baseline (by IQM) and the verdict: the block the README shows,
    linking to ``page``."""
    lines = [
        "| task | FPO-UCB(S): seeds, IQM [95% CI] | strongest baseline: seeds, IQM [95% CI] | "
        "P(FPO-UCB(S) > it) [95% CI] | FPO beats every baseline |",
        "|---|---|---|---|---|",
    ]
    for label, comparison in tasks:
        rows = comparison["methods"]
        baselines = [m for m in rows if not m.startswith("fpo")]
        if "fpo_ucb_s" not in rows or not baselines:
            continue
        best = max(baselines, key=lambda m: rows[m]["iqm"].value)
        ref = rows["fpo_ucb_s"]
        fewest = min(rows[m]["seeds"] for m in ["fpo_ucb_s", *baselines])
        verdict = comparison["verdict"] + (
            f" (at {fewest} seeds)"
            if fewest < MIN_RUNS
            else f" (at {fewest} seeds: too few to trust)"
            if fewest < FEW_SEEDS
            else ""
        )
        lines.append(
            f"| {label} | {ref['seeds']}, {ref['iqm'].format()} | `{best}`: {rows[best]['seeds']}, "
            f"{rows[best]['iqm'].format()} | {rows[best]['improvement'].format(2)} | {verdict} |"
        )
    return "\n".join(
        [
            README_START,
            *lines,
            "",
            f"Every method, the paper's medians and what each verdict rests on: "
            f"[{page}]({page}) (generated by `recipes/summary.py`).",
            README_END,
        ]
    )


def update_readme(readme: Path, block: str) -> None:
    """Replaces the text between the summary markers of ``readme`` with ``block``."""
    text = readme.read_text()
    start, end = text.find(README_START), text.find(README_END)
    if start < 0 or end < start:
        raise ValueError(f"--readme {readme} has no {README_START} ... {README_END} block to replace")
    readme.write_text(text[:start] + block + text[end + len(README_END) :])


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--task",
        action="append",
        required=True,
        metavar="LABEL=FOLDER",
        help="a task's label and its experiment folder (repeat, in the page's order)",
    )
    p.add_argument("--out", required=True, help="the page to write (its folder's about.md goes on top)")
    p.add_argument("--readme", default=None, help="a README whose summary block gets the headline rows")
    args = p.parse_args(argv)
    out = Path(args.out).resolve()
    tasks = []
    for item in args.task:
        label, _, folder = item.partition("=")
        if not label or not folder or not (Path(folder) / "runs").is_dir():
            p.error(f"--task takes LABEL=FOLDER with FOLDER an experiment folder (with runs/), got {item!r}")
        tasks.append((label, Path(folder).resolve()))
    about = out.parent / "about.md"
    lines = ["# Experiments", "", "*Generated by `recipes/summary.py` from the run folders; do not edit.*", ""]
    if about.exists():
        lines += [about.read_text().strip(), ""]
    lines += [
        "Per task, final J of the trained policy under p(θ) over the seeds: the interquartile mean (IQM) and the "
        "median, each with its 95% percentile-bootstrap interval, and the probability of improvement "
        "P(fpo_ucb_s > X), the chance that a run of FPO-UCB(S) ends above a run of X (0.5: a tie), with its "
        "interval (Agarwal et al., NeurIPS 2021). The sentence under each table reads the intervals against "
        "the baselines (every method but FPO's), not the medians. The paper's medians used its own budgets, "
        "seeds and reward constants: only the ordering compares.",
        "",
    ]
    comparisons = []
    for label, folder in tasks:
        section, comparison = task_section(label, folder, out)
        lines += section
        comparisons.append((label, comparison))
    lines += [
        "Command:",
        "",
        "```",
        shlex.join(["python", "recipes/summary.py", *(argv if argv is not None else sys.argv[1:])]),
        "```",
        "",
    ]
    page = "\n".join(lines)
    out.write_text(page)
    if args.readme is not None:
        readme = Path(args.readme).resolve()
        update_readme(readme, headline_rows(comparisons, os.path.relpath(out, readme.parent)))
    print(page)
    return page


if __name__ == "__main__":
    main()
