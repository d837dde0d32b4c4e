"""Seconds per BO step of FPO-UCB and FPO-FITBO as the data grow.

    python benchmarks/bo_scaling.py --task cliff --sizes 100 500 --repeats 3
    python benchmarks/bo_scaling.py --task half_cheetah --sizes 100 500 1000 --repeats 3

``--task`` shapes the synthetic data like that task's BO inputs: ``cliff`` ψ ∈ R²
(a Beta's two parameters) and a 1-D state fingerprint; ``half_cheetah`` ψ ∈ [0, 1]
(p(θ = 4)) and HalfCheetah's 17-D state fingerprint (34 columns), drifting as a
policy learns, over the paper's 1000 iterations. For each n, what BOSchedule does
every iteration:
- UCB, three variants measured in the same run: the GP refit on n points
  warm-started from the fit on n − 1 and one UCB proposal, with the
  hyperparameters fit on all points (the reference), on all points without the
  Hellinger kernel's kept H² (recomputed at every kernel call, as before it was
  kept; with it, a fit or proposal computes H² only for the new point's row;
  the cheaper H² formula and the repeated-block shortcut are in both), and on the most
  recent ``--fit-window`` points (``ucb_fit_max_points``; the GP conditions on all);
  plus a cold fit on all points;
- FITBO, with each likelihood (the warped one, the default, and the linearised
  one): the M = 20 elliptical-slice chains continued for the warm burn-in (10
  steps, on the most recent 100 points) from their state on n − 1 points
  (which themselves had the first call's 300-step burn-in), and one FITBO
  proposal (the g-GPs condition on the same 100 most recent points, as
  BOSchedule does).
Writes ``<out>.md`` and ``<out>.json`` (default ``benchmarks/results/bo_scaling[_<task>]``, no suffix for the cliff).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

import torch
from botorch.acquisition import UpperConfidenceBound
from botorch.models.transforms.input import Normalize

from torchrl_fpo.bo.fitbo import FITBO, FITBOSampler, build_g_model, fpo_kernel_family
from torchrl_fpo.bo.kernels import HellingerKernel
from torchrl_fpo.bo.model import FPOInputs, fit_fpo_gp, make_fpo_gp
from torchrl_fpo.bo.proposal import maximize_over_psi, ucb
from torchrl_fpo.runs import provenance

ROOT = Path(__file__).resolve().parents[1]

LIKELIHOODS = ("warped", "linearised")  # FITBO's default first: the ratio column is against it

TASKS = {
    "cliff": (FPOInputs(psi_dim=2, fingerprint_dim=1), torch.tensor([[0.1, 0.1], [5.0, 5.0]], dtype=torch.float64)),
    "half_cheetah": (FPOInputs(psi_dim=1, fingerprint_dim=17), torch.tensor([[0.0], [1.0]], dtype=torch.float64)),
}


def synthetic_cliff(n, seed):
    """A J surface shaped like the cliff walker's: smooth in ψ, drifting with n/N and the fingerprint."""
    g = torch.Generator().manual_seed(seed)
    psi = 0.1 + 4.9 * torch.rand(n, 2, generator=g, dtype=torch.float64)
    it = torch.linspace(0, 1, n, dtype=torch.float64).unsqueeze(-1)
    mu = 0.8 * it + 0.05 * torch.randn(n, 1, generator=g, dtype=torch.float64)
    sd = 0.2 + 0.05 * torch.rand(n, 1, generator=g, dtype=torch.float64)
    mean_q = psi[:, :1] / psi.sum(-1, keepdim=True)
    y = 450 * it - 300 * (mean_q - 0.5) ** 2 + 100 * mu + 20 * torch.randn(n, 1, generator=g, dtype=torch.float64)
    return torch.cat([psi, it, mu, sd], -1), y


def synthetic_half_cheetah(n, seed, iterations=1000):
    """HalfCheetah-shaped: 17 state means random-walking and trending with learning, their stds
    drifting; J from −1170 rising by 600 over the run (the range of the real FPO-UCB(S) run),
    weakly ψ-dependent, noise 25."""
    g = torch.Generator().manual_seed(seed)
    d = 17
    psi = torch.rand(n, 1, generator=g, dtype=torch.float64)
    it = torch.arange(n, dtype=torch.float64).unsqueeze(-1) / iterations
    walk = torch.cumsum(0.05 * torch.randn(n, d, generator=g, dtype=torch.float64), 0)
    mu = walk + 2 * it * torch.linspace(-1, 1, d, dtype=torch.float64)
    sd = torch.exp(-0.5 + 0.3 * torch.tanh(walk / 3) + 0.1 * torch.randn(n, d, generator=g, dtype=torch.float64))
    y = (
        -1170
        + 600 * it
        + 40 * torch.sin(3 * psi)
        + 30 * mu[:, :1]
        + 25 * torch.randn(n, 1, generator=g, dtype=torch.float64)
    )
    return torch.cat([psi, it, mu, sd], -1), y


SYNTHETIC = {"cliff": synthetic_cliff, "half_cheetah": synthetic_half_cheetah}


def _ucb_step(X, Y, layout, bounds, window, seed):
    """(warm refit s, proposal s) for one BOSchedule UCB step on n points; the step on n − 1 (fit and
    proposal, which leave the kernel's H² for n − 1 points behind) done untimed."""
    prev, _ = fit_fpo_gp(make_fpo_gp(X[:-1], Y[:-1], layout, bounds), max_points=window)
    maximize_over_psi(ucb(prev, 2.0), layout, bounds, X[-2, layout.psi_dim :], seed=seed)
    t = time.perf_counter()
    model, _ = fit_fpo_gp(make_fpo_gp(X, Y, layout, bounds), previous=prev, max_points=window)
    fit = time.perf_counter() - t
    t = time.perf_counter()
    maximize_over_psi(ucb(model, 2.0), layout, bounds, X[-1, layout.psi_dim :], seed=seed)
    prop = time.perf_counter() - t
    t = time.perf_counter()  # the same proposal with BoTorch's UCB, its raw samples one GP call each
    maximize_over_psi(UpperConfidenceBound(model, beta=4.0), layout, bounds, X[-1, layout.psi_dim :], seed=seed)
    return fit, prop, time.perf_counter() - t


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--task", choices=sorted(TASKS), default="cliff")
    p.add_argument(
        "--out",
        default=None,
        help="output prefix (writes <out>.md and <out>.json); default "
        "benchmarks/results/bo_scaling (cliff) or bo_scaling_<task>",
    )
    p.add_argument("--sizes", nargs="+", type=int, default=[25, 100, 250, 500])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--fit-window", type=int, default=200, help="ucb_fit_max_points of the windowed variant")
    p.add_argument("--no-fitbo", dest="fitbo", action="store_false", help="UCB only")
    p.add_argument(
        "--fitbo-burn-in",
        type=int,
        default=300,
        help="the first FITBO call's chain length, before the timed warm call (BOSchedule's: 300)",
    )
    args = p.parse_args(argv)
    if args.fitbo_burn_in < 1:
        p.error(f"--fitbo-burn-in must be >= 1, got {args.fitbo_burn_in}")
    torch.set_num_threads(args.threads)
    layout, bounds = TASKS[args.task]
    synthetic = SYNTHETIC[args.task]
    variants = {
        "all points": (None, True),
        "all points, no H² reuse": (None, False),
        f"most recent {args.fit_window}": (args.fit_window, True),
    }
    med = lambda v: sorted(v)[len(v) // 2]  # noqa: E731
    rows = []
    for n in args.sizes:
        times = {k: ([], [], []) for k in variants}
        cold = []
        fb_sample, fb_prop = {lik: [] for lik in LIKELIHOODS}, {lik: [] for lik in LIKELIHOODS}
        for r in range(args.repeats):
            X, Y = synthetic(n, r)
            for name, (window, reuse) in variants.items():
                HellingerKernel.cache_max_numel = 2**24 if reuse else 0
                for i, v in enumerate(_ucb_step(X, Y, layout, bounds, window, r)):
                    times[name][i].append(v)
            HellingerKernel.cache_max_numel = 2**24
            t = time.perf_counter()
            fit_fpo_gp(make_fpo_gp(X, Y, layout, bounds))
            cold.append(time.perf_counter() - t)
            if args.fitbo:
                fam = fpo_kernel_family(layout)
                norm = Normalize(layout.dim, indices=layout.psi_cols, bounds=bounds)
                norm.eval()

                def window(Xa, Ya):  # what BOSchedule hands FITBO: the last 100 points, y standardised on them
                    Xw, Yw = Xa[-100:], Ya[-100:].squeeze(-1)
                    return Xw, (Yw - Yw.mean()) / Yw.std()

                for lik in LIKELIHOODS:
                    sampler = FITBOSampler(
                        fam, 20, burn_in=args.fitbo_burn_in, warm_burn_in=10, max_points=100, likelihood=lik, seed=r
                    )
                    Xp, yp = window(X[:-1], Y[:-1])
                    sampler.sample(norm(Xp), yp)
                    Xw, yw = window(X, Y)
                    t = time.perf_counter()
                    samples = sampler.sample(norm(Xw), yw)
                    fb_sample[lik].append(time.perf_counter() - t)
                    t = time.perf_counter()
                    acq = FITBO(*build_g_model(Xw, yw, samples, fam, input_transform=norm))
                    maximize_over_psi(acq, layout, bounds, X[-1, layout.psi_dim :], seed=r)
                    fb_prop[lik].append(time.perf_counter() - t)
        ref = med(times["all points"][0]) + med(times["all points"][1])
        row = {"n": n, "cold_fit_s": med(cold), "ucb": {}}
        for name, (fit, prop, prop_botorch) in times.items():
            step = med(fit) + med(prop)
            row["ucb"][name] = {
                "warm_fit_s": med(fit),
                "proposal_s": med(prop),
                "bo_step_s": step,
                "step_over_all_points": step / ref,
                "proposal_botorch_ucb_s": med(prop_botorch),
            }
        if args.fitbo:
            row["fitbo"] = {
                lik: {
                    "sample_s": med(fb_sample[lik]),
                    "proposal_s": med(fb_prop[lik]),
                    "bo_step_s": med(fb_sample[lik]) + med(fb_prop[lik]),
                }
                for lik in LIKELIHOODS
            }
        rows.append(row)
        print(json.dumps(row), flush=True)
    md = [
        "| n points | UCB hyperparameters fit on | warm refit (s) | proposal (s) | BO step (s) | step / all points "
        "| proposal with BoTorch's UCB (s) | its time / ours |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        md += [
            f"| {row['n']} | {name} | {v['warm_fit_s']:.2f} | {v['proposal_s']:.2f} | {v['bo_step_s']:.2f} | "
            f"{v['step_over_all_points']:.2f} | {v['proposal_botorch_ucb_s']:.2f} | "
            f"{v['proposal_botorch_ucb_s'] / v['proposal_s']:.2f} |"
            for name, v in row["ucb"].items()
        ]
    md += ["", "| n points | UCB: cold fit, all points (s) |", "|---|---|"]
    md += [f"| {r['n']} | {r['cold_fit_s']:.2f} |" for r in rows]
    if args.fitbo:
        md += [
            "",
            "| n points | FITBO likelihood | 20 chains × 10 steps (s) | proposal (s) | BO step (s) | step / warped |",
            "|---|---|---|---|---|---|",
        ]
        md += [
            f"| {r['n']} | {lik} | {v['sample_s']:.2f} | {v['proposal_s']:.2f} | {v['bo_step_s']:.2f} | "
            f"{v['bo_step_s'] / r['fitbo']['warped']['bo_step_s']:.2f} |"
            for r in rows
            for lik, v in r["fitbo"].items()
        ]
    cmd = shlex.join(["python", "benchmarks/bo_scaling.py", *(argv if argv is not None else sys.argv[1:])])
    load = os.getloadavg()[0]
    prov = provenance(ROOT)
    note = (
        f"\n\nMedian of {args.repeats} repeats, {args.threads} torch thread(s), synthetic {args.task}-shaped data "
        f"(ψ: {layout.psi_dim}-D, fingerprint: {layout.fingerprint_dim}-D). 1-min load average at the end: "
        f"{load:.1f} on {os.cpu_count()} cores. The proposal is ours (`bo.proposal.ucb`: the optimiser's batch of "
        "single points sent to the GP as one set) and, on the same model and seed, BoTorch's "
        f"`UpperConfidenceBound` (one GP call per point). Commit {prov.get('git_commit', '?')}"
        f"{' (dirty tree)' if prov.get('git_dirty') else ''}. Command: `{cmd}`\n"
    )
    stem = "bo_scaling" if args.task == "cliff" else f"bo_scaling_{args.task}"
    out = Path(args.out) if args.out else ROOT / "benchmarks" / "results" / stem
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text("\n".join(md) + note)
    out.with_suffix(".json").write_text(
        json.dumps({"rows": rows, "command": cmd, "load_average": load, "provenance": prov}, indent=2)
    )
    print("\n".join(md) + note)


if __name__ == "__main__":
    main()
