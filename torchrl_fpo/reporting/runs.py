"""Run folders read back for a report: each finished run's summary and metrics, the variants of a method
told apart by their settings, the runs still unfinished."""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

__all__ = ["load_runs", "label_variants", "read_metrics", "unfinished_runs"]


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
# (The tuning.* keys act only through the methods' own options, the UCB surrogate's fit_max_points and
# refit_every, the BO schedule's psi_search and EPOpt's epsilon and tail, which are compared.)
_NEUTRAL = {
    "seed",
    "output_dir",
    "progress",
    "threads",
    "resume",
    "checkpoint_every",
    "policy_every",
    "env.options.num_threads",
    "env.options.num_processes",
    "env.options.row_backend",
    "tuning.ucb_fit_max_points",
    "tuning.ucb_refit_every",
    "tuning.bo_psi_search",
    "tuning.epopt_epsilon",
    "tuning.epopt_tail",
}


def label_variants(runs: list[dict]) -> list[dict]:
    """Runs of one method trained with different settings (a multirun over ``optimizer.max_kl=0.01,0.02``, say)
    relabelled ``method[max_kl=0.02]`` by the settings that differ, so that no report pools them.

    Raises:
        ValueError: if two runs have the same setting and seed (the same run twice).
    """
    from torchrl_fpo.runs import flatten_config, upgrade_config

    def setting(r):
        flat = flatten_config(upgrade_config(r.get("config", {})))
        return {
            k: v
            for k, v in flat.items()
            if k not in _NEUTRAL and not k.startswith("logger.") and not k.endswith(".seed")
        }

    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in runs:
        groups[(r["env"], r["method"])].append(r)
    out = []
    for (_, method), rs in groups.items():
        settings = [setting(r) for r in rs]
        keys = sorted({k for s in settings for k in s if any(s.get(k) != t.get(k) for t in settings)})
        seen: dict[tuple, str] = {}
        for r, s in zip(rs, settings):
            label = (
                method if not keys else method + "[" + ",".join(f"{k.split('.')[-1]}={s.get(k)}" for k in keys) + "]"
            )
            if (label, r["seed"]) in seen:
                raise ValueError(
                    f"two runs of {label} with seed {r['seed']}: {seen[(label, r['seed'])]} and "
                    f"{r['path']} (the same run twice; remove one)"
                )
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
                raise ValueError(
                    f"{path}, line {line}: {len(r) - 1 + len(r[None])} cells for the header's "
                    f"{len(reader.fieldnames)} columns"
                )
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
        out.append(
            {
                "method": cfg["method"]["name"],
                "seed": cfg["seed"],
                "iterations_done": done,
                "iterations": cfg["iterations"],
                "path": str(d),
            }
        )
    return out
