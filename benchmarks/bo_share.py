"""FPO's BO step as a share of a real HalfCheetah SRE iteration at the paper's batch, with the GP pre-filled
to n points of a recorded run.

    python benchmarks/bo_share.py --data tests/data/bo_half_cheetah_sre.pt --prefill 900 --iterations 15

A FPO-UCB(S) run of the HalfCheetah SRE task is built by ``recipes/train.py``'s own ``build`` (12,500 steps
over 25 rows per iteration, 1000 iterations, one thread). Its schedule is then loaded with the first
``--prefill`` observations of the recorded data (``benchmarks/bo_record.py``: the GP inputs, J and the
GP's hyperparameters of a real FPO-UCB(S) run of the task) and its trainer placed at iteration ``--prefill``
(the GP's iteration input n/N = prefill / 1000), so that the next ``--iterations`` iterations are the
run's iterations ``prefill + 1, ...``: each collects a batch, updates the policy, estimates J, refits the
GP on n points and proposes ψ. The figures are medians over those iterations of the metrics the trainer
records (``bo_fit_s + bo_acq_s`` against the iteration's wall time).

The same is done for each of three variants in one process, one after the other:
- ``default``: the task's configuration as it is (the package's UCB; ψ by the grid search, the GP's
  hyperparameters re-optimised every 4th point);
- ``multistart``: the same with BoTorch's multi-start L-BFGS-B search over ψ and a refit at every point
  (``method.schedule.psi_search=multistart tuning.ucb_refit_every=1``, the settings before);
- ``botorch``: as ``multistart``, with BoTorch's own ``UpperConfidenceBound`` as the acquisition (one GP
  call per candidate point).
The share is given as the mean over the iterations of ``bo_fit_s + bo_acq_s`` over the mean iteration
(a refit every 4th iteration counts at its rate) and as the median of the per-iteration shares.
Writes ``<out>.md`` and ``<out>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import sys
from pathlib import Path

import torch
from botorch.acquisition import UpperConfidenceBound

from torchrl_fpo.bo import surrogates
from torchrl_fpo.runs import compose_train_config, provenance
from torchrl_fpo.schedules import ScheduleContext

ROOT = Path(__file__).resolve().parents[1]

PARTS = ("collect_s", "update_s", "eval_s", "bo_fit_s", "bo_acq_s")


def _botorch_ucb(model, kappa=2.0):
    return UpperConfidenceBound(model, beta=float(kappa) ** 2)


VARIANTS = {  # name -> (overrides, BoTorch's UCB as the acquisition)
    "default": ([], False),
    "multistart": (["method.schedule.psi_search=multistart", "tuning.ucb_refit_every=1"], False),
    "botorch": (["method.schedule.psi_search=multistart", "tuning.ucb_refit_every=1"], True),
}
LABELS = {
    "default": "ours, the task's settings (grid search over ψ, refit every 4th point)",
    "multistart": "ours, multi-start search, refit at every point",
    "botorch": "BoTorch's `UpperConfidenceBound`, multi-start, refit at every point",
}


def measure(data: dict, prefill: int, iterations: int, variant: str, seed: int) -> list[dict]:
    from torchrl_fpo.runs.build import build

    overrides, botorch_ucb = VARIANTS[variant]
    cfg = compose_train_config(
        ROOT / "recipes" / "config",
        ["env=half_cheetah_sre", "method=fpo_ucb_s", f"seed={seed}", "threads=1", "progress=false", *overrides],
    )
    built = build(cfg)
    trainer = built.trainer
    try:
        schedule = trainer.schedule
        trainer.start()  # J(π_0): the first context's rollouts give the fingerprint
        state = schedule.state_dict()
        state.update(
            X=data["X"][:prefill].clone(),
            Y=data["Y"][:prefill].reshape(-1).clone(),
            layout=[int(v) for v in data["layout"]],
            gp=data["gp"],
        )
        schedule.load_state_dict(state)
        trainer.context = ScheduleContext(prefill, trainer.iterations, trainer.context.evaluation)
        original = surrogates.ucb
        if botorch_ucb:
            surrogates.ucb = _botorch_ucb
        try:
            rows = [trainer.step() for _ in range(iterations)]
        finally:
            surrogates.ucb = original
    finally:
        trainer.shutdown()
    walls = [r["wall_s"] for r in rows]
    for r, before in zip(rows, [None, *walls[:-1]]):
        r["iteration_s"] = r["wall_s"] - before if before is not None else float("nan")
    return rows[1:]  # the first iteration's wall time includes the start (J of π_0)


def summarise(rows: list[dict]) -> dict:
    med = {k: statistics.median(r[k] for r in rows) for k in (*PARTS, "iteration_s")}
    shares = [(r["bo_fit_s"] + r["bo_acq_s"]) / r["iteration_s"] for r in rows]
    mean = {k: statistics.fmean(r[k] for r in rows) for k in (*PARTS, "iteration_s")}
    return {
        **med,
        "bo_s": med["bo_fit_s"] + med["bo_acq_s"],
        "bo_share": statistics.median(shares),
        "mean": mean,
        "bo_share_mean": (mean["bo_fit_s"] + mean["bo_acq_s"]) / mean["iteration_s"],
        "bo_points": [int(rows[0]["bo_points"]), int(rows[-1]["bo_points"])],
        "iterations": len(rows),
        "first_iteration": int(rows[0]["iteration"]),
    }


def to_markdown(res: dict, command: str, prov: dict, load: tuple[float, float]) -> str:
    lines = [
        "# FPO's BO step inside a HalfCheetah SRE run at the paper's batch",
        "",
        f"Command: `{command}`  ",
        f"Commit {prov.get('git_commit', '?')}"
        f"{' (dirty tree)' if prov.get('git_dirty') else ''}; torch {prov['versions'].get('torch')}, "
        f"botorch {prov['versions'].get('botorch')}, gpytorch {prov['versions'].get('gpytorch')}; "
        f"{prov.get('cpu_count')} CPUs ({prov.get('cpu')}); load average {load[0]:.1f} at the start, "
        f"{load[1]:.1f} at the end.",
        "",
        f"FPO-UCB(S), 12,500 steps over 25 rows per iteration, the GP pre-filled with {res['prefill']} points of "
        f"a recorded run ({res['source']}); the run's iterations {res['default']['first_iteration']}–"
        f"{res['default']['first_iteration'] + res['default']['iterations'] - 1}: each part's mean per iteration "
        "(a GP refit every 4th iteration counts at that rate), the BO step's share of the mean iteration, and "
        "the median of the per-iteration shares.",
        "",
        "| variant | collect (s) | update (s) | J estimate (s) | GP refit (s) | proposal (s) | iteration (s) "
        "| BO step / iteration (mean) | per-iteration share (median) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key in VARIANTS:
        s, m = res[key], res[key]["mean"]
        lines.append(
            f"| {LABELS[key]} | {m['collect_s']:.2f} | {m['update_s']:.2f} | {m['eval_s']:.2f} | "
            f"{m['bo_fit_s']:.3f} | {m['bo_acq_s']:.3f} | {m['iteration_s']:.2f} | "
            f"{100 * s['bo_share_mean']:.1f} % | {100 * s['bo_share']:.1f} % |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=ROOT / "tests" / "data" / "bo_half_cheetah_sre.pt")
    p.add_argument("--prefill", type=int, default=900)
    p.add_argument(
        "--iterations", type=int, default=17, help="iterations per variant (the first, the run's start, is not counted)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out",
        default=str(ROOT / "benchmarks" / "results" / "bo_share"),
        help="output prefix (writes <out>.md and <out>.json)",
    )
    p.add_argument("--report-only", action="store_true", help="rewrite <out>.md from <out>.json, measuring nothing")
    args = p.parse_args(argv)
    if args.report_only:
        saved = json.loads(Path(args.out).with_suffix(".json").read_text())
        md = to_markdown(saved, saved["command"], saved["provenance"], tuple(saved["load_average"]))
        Path(args.out).with_suffix(".md").write_text(md)
        print(md)
        return saved
    if args.iterations < 2:
        p.error(f"--iterations must be >= 2 (the first is the run's start), got {args.iterations}")
    data = torch.load(args.data, weights_only=True)
    if not 1 <= args.prefill <= data["X"].shape[0]:
        p.error(f"--prefill must be between 1 and the recorded points ({data['X'].shape[0]}), got {args.prefill}")
    torch.set_num_threads(1)
    load0 = os.getloadavg()[0]
    prov = provenance(ROOT)  # at the start: the tree the measured code was imported from
    res = {"prefill": args.prefill, "source": data["source"]}
    for key in VARIANTS:
        rows = measure(data, args.prefill, args.iterations, key, args.seed)
        res[key] = summarise(rows)
        res[f"{key}_rows"] = [{k: r[k] for k in (*PARTS, "iteration_s", "iteration", "bo_points")} for r in rows]
        print(json.dumps(res[key]), flush=True)
    load = (load0, os.getloadavg()[0])
    command = shlex.join(["python", "benchmarks/bo_share.py", *(argv if argv is not None else sys.argv[1:])])
    md = to_markdown(res, command, prov, load)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(md)
    out.with_suffix(".json").write_text(
        json.dumps({"command": command, "provenance": prov, "load_average": load, **res}, indent=2)
    )
    print(md)
    return res


if __name__ == "__main__":
    main()
