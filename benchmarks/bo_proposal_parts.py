"""Where FPO-UCB's ψ proposal spends its time as the GP grows, HalfCheetah-shaped (a 1-D ψ, searched on the grid).

    python benchmarks/bo_proposal_parts.py --sizes 250 500 1000 --repeats 5 \
        --iterations-from experiments/half_cheetah_sre_cost/runs/fpo_ucb_s/seed0

The HalfCheetah SRE configs propose ψ with ``BOSchedule(psi_search="grid")`` and re-optimise the GP's
hyperparameters only every 4th point, so at most iterations the BO step is the proposal alone: a GP
rebuilt on all n points with the kept hyperparameters, then :func:`~torchrl_fpo.bo.proposal.
maximize_over_psi_on_grid`. Its parts, timed one after another on the same model (synthetic
HalfCheetah-shaped data of ``benchmarks/bo_scaling.py``; the step on n − 1 points done untimed first, so
the kernel's kept H² is there as in a run):

- *posterior caches*: the first posterior call (one point), where the n × n training covariance is
  factorised: O(n³), rebuilt whenever the data change. Two ways, measured on the same data: ``dense``,
  the package's (:class:`~torchrl_fpo.bo.proposal.PointwiseUCB` on FPO's GP: one Cholesky factor for the
  mean and the variance), and ``gpytorch``, the GP's own ``posterior`` (under BoTorch's ``fast_pred_var``
  GPyTorch factorises it for the mean's solve and again for a root of its inverse);
- *grid*: α on the 256 grid values of ψ in one batch, the caches built;
- *refinement*: L-BFGS-B from the best grid value.

*Whole proposal* times :func:`maximize_over_psi_on_grid` on a fresh model of the same data (its parts
then run inside it). With ``--iterations-from RUN`` the table sets each against the mean iteration
time of that run's iterations 901–1000 (from the ``wall_s`` of its ``metrics.csv``). Writes
``benchmarks/results/bo_proposal_parts.md`` and ``.json`` (``--out`` to change), with the command and
provenance.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import statistics
import sys
import time
from pathlib import Path

import torch
from bo_scaling import synthetic_half_cheetah
from botorch.generation.gen import gen_candidates_scipy

from torchrl_fpo.bo.model import FPOInputs, fit_fpo_gp, make_fpo_gp, warm_start
from torchrl_fpo.bo.proposal import fix_context, maximize_over_psi_on_grid, ucb
from torchrl_fpo.runs import provenance

ROOT = Path(__file__).resolve().parents[1]

LAYOUT = FPOInputs(psi_dim=1, fingerprint_dim=17)
BOUNDS = torch.tensor([[0.0], [1.0]], dtype=torch.float64)
POSTERIORS = ("dense", "gpytorch")


def _model(X, Y, previous):
    """The GP on all points with ``previous``'s hyperparameters and kept H² (a step without a refit)."""
    model = make_fpo_gp(X, Y, LAYOUT, BOUNDS)
    warm_start(model, previous)
    model.eval()
    return model


def measure(n: int, seed: int, points: int = 256, posterior: str = "dense") -> dict:
    """The parts of one proposal on ``n`` points (seconds), the posterior computed the ``posterior`` way."""
    if posterior not in POSTERIORS:
        raise ValueError(f"posterior must be one of {POSTERIORS}, got {posterior!r}")
    return _measure(n, seed, points, dense=posterior == "dense")


def _measure(n: int, seed: int, points: int, dense: bool) -> dict:
    X, Y = synthetic_half_cheetah(n, seed)
    prev, _ = fit_fpo_gp(make_fpo_gp(X[:-1], Y[:-1], LAYOUT, BOUNDS), max_points=200)
    prev.train()
    prev.eval()
    maximize_over_psi_on_grid(
        ucb(prev, 2.0, dense=dense), LAYOUT, BOUNDS, X[-2, 1:], points=points
    )  # the step on n − 1
    context = X[-1, 1:]

    model = _model(X, Y, prev)
    ff = fix_context(ucb(model, 2.0, dense=dense), LAYOUT, context)
    grid = torch.linspace(0, 1, points, dtype=torch.float64).reshape(-1, 1, 1)
    t0 = time.perf_counter()
    with torch.no_grad():
        ff(grid[:1])
    t1 = time.perf_counter()
    with torch.no_grad():
        values = ff(grid)
    t2 = time.perf_counter()
    best = int(values.argmax())
    gen_candidates_scipy(
        grid[best : best + 1].clone(), ff, lower_bounds=BOUNDS[0], upper_bounds=BOUNDS[1], options={"maxiter": 200}
    )
    t3 = time.perf_counter()

    fresh = _model(X, Y, prev)
    t = time.perf_counter()
    maximize_over_psi_on_grid(ucb(fresh, 2.0, dense=dense), LAYOUT, BOUNDS, context, points=points)
    whole = time.perf_counter() - t
    return {"caches_s": t1 - t0, "grid_s": t2 - t1, "refine_s": t3 - t2, "whole_s": whole}


def mean_iteration_s(run: Path, first: int = 901, last: int = 1000) -> float:
    """The mean wall time of a run's iterations ``first``..``last``: the growth of ``wall_s`` (``metrics.csv``)
    over them divided by their number (``wall_s`` is written to 4 significant digits, so single differences
    late in a run are whole seconds; their mean is not)."""
    path = run / "metrics.csv"
    if not path.is_file():
        raise FileNotFoundError(f"--iterations-from {run}: no metrics.csv there (a run folder of recipes/train.py)")
    wall = {int(r["iteration"]): float(r["wall_s"]) for r in csv.DictReader(open(path))}
    if first - 1 not in wall or last not in wall:
        raise ValueError(f"--iterations-from {run}: its metrics.csv lacks iteration {first - 1} or {last}")
    return (wall[last] - wall[first - 1]) / (last - first + 1)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", nargs="+", type=int, default=[250, 500, 1000])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument(
        "--iterations-from",
        default=None,
        help="a finished 1000-iteration FPO-UCB(S) run folder: the parts as shares of its iterations",
    )
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bo_proposal_parts"))
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    if any(n < 3 for n in args.sizes):
        p.error(f"--sizes must be >= 3, got {args.sizes}")
    torch.set_num_threads(1)
    prov, load = provenance(ROOT), os.getloadavg()
    iteration = mean_iteration_s(Path(args.iterations_from)) if args.iterations_from else None
    rows = []
    for n in args.sizes:
        runs = {k: [] for k in POSTERIORS}
        for r in range(args.repeats):  # the two ways in turn, so a slow spell of the machine hits both
            for way in POSTERIORS:
                runs[way].append(measure(n, r, posterior=way))
        for way in POSTERIORS:
            row = {
                "n": n,
                "posterior": way,
                **{k: statistics.median(x[k] for x in runs[way]) for k in runs[way][0]},
                "runs": runs[way],
            }
            rows.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "runs"}), flush=True)

    def share(x):
        return f"{100 * x / iteration:.1f} %" if iteration else "–"

    md = [
        "# FPO-UCB's proposal: its parts as the GP grows",
        "",
        "| n points | posterior | posterior caches (s) | grid, 256 ψ (s) | refinement (s) | parts together (s) | "
        "whole proposal (s) | whole / gpytorch's | whole proposal / iteration | caches / iteration |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    ref = {r["n"]: r["whole_s"] for r in rows if r["posterior"] == "gpytorch"}
    for r in rows:
        parts = r["caches_s"] + r["grid_s"] + r["refine_s"]
        md.append(
            f"| {r['n']} | {r['posterior']} | {r['caches_s']:.3f} | {r['grid_s']:.3f} | {r['refine_s']:.3f} | "
            f"{parts:.3f} | {r['whole_s']:.3f} | {r['whole_s'] / ref[r['n']]:.2f} | {share(r['whole_s'])} | "
            f"{share(r['caches_s'])} |"
        )
    cmd = shlex.join(["python", "benchmarks/bo_proposal_parts.py", *(argv if argv is not None else sys.argv[1:])])
    v = prov["versions"]
    md += [
        "",
        f"Medians of {args.repeats} repeats, one torch thread, synthetic HalfCheetah-shaped data (ψ 1-D, "
        "fingerprint 17-D). "
        + (
            f"*Iteration*: {iteration:.3f} s, the mean of iterations 901–1000 of `{args.iterations_from}`. "
            if iteration
            else ""
        )
        + f"Command: `{cmd}`",
        "",
        f"Commit {prov['git_commit']} (uncommitted changes: {prov['git_dirty']}); torch {v['torch']}, botorch "
        f"{v['botorch']}, gpytorch {v['gpytorch']}; Python {prov['python']}; {prov['cpu_count']} CPUs "
        f"({prov['cpu']}); load average {load[0]:.2f} at the start.",
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text("\n".join(md) + "\n")
    out.with_suffix(".json").write_text(
        json.dumps(
            {"rows": rows, "iteration_s": iteration, "command": cmd, "provenance": prov, "load_average_at_start": load},
            indent=2,
        )
    )
    print("\n".join(md))


if __name__ == "__main__":
    main()
