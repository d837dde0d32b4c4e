"""Seconds per BO step of FPO-UCB and FPO-FITBO as the data grow
(cliff-walker-shaped inputs: ψ ∈ R², the iteration, a 1-D state fingerprint).

    python benchmarks/bo_scaling.py --sizes 25 100 250 500 --repeats 3

For each n, what BOSchedule does every iteration:
- UCB: the GP refit on n points warm-started from the fit on n − 1, a cold fit
  for reference, and one UCB proposal;
- FITBO: the M = 20 elliptical-slice chains continued for the warm burn-in (10
  steps, on the most recent 100 points) from their state on n − 1 points
  (which themselves had the first call's 300-step burn-in), and one FITBO
  proposal (the g-GPs condition on the same 100 most recent points, as
  BOSchedule does).
Writes benchmarks/results/bo_scaling.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from botorch.models.transforms.input import Normalize  # noqa: E402

from torchrl_fpo.bo.fitbo import FITBO, FITBOSampler, build_g_model, fpo_kernel_family  # noqa: E402
from torchrl_fpo.bo.model import FPOInputs, fit_fpo_gp, make_fpo_gp  # noqa: E402
from torchrl_fpo.bo.proposal import maximize_over_psi, ucb  # noqa: E402

LAYOUT = FPOInputs(psi_dim=2, fingerprint_dim=1)
BOUNDS = torch.tensor([[0.1, 0.1], [5.0, 5.0]], dtype=torch.float64)


def synthetic(n, seed):
    """A J surface shaped like the cliff walker's: smooth in ψ, drifting with n/N and the fingerprint."""
    g = torch.Generator().manual_seed(seed)
    psi = 0.1 + 4.9 * torch.rand(n, 2, generator=g, dtype=torch.float64)
    it = torch.linspace(0, 1, n, dtype=torch.float64).unsqueeze(-1)
    mu = 0.8 * it + 0.05 * torch.randn(n, 1, generator=g, dtype=torch.float64)
    sd = 0.2 + 0.05 * torch.rand(n, 1, generator=g, dtype=torch.float64)
    mean_q = psi[:, :1] / psi.sum(-1, keepdim=True)
    y = 450 * it - 300 * (mean_q - 0.5) ** 2 + 100 * mu + 20 * torch.randn(n, 1, generator=g, dtype=torch.float64)
    return torch.cat([psi, it, mu, sd], -1), y


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--sizes", nargs="+", type=int, default=[25, 100, 250, 500])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-fitbo", dest="fitbo", action="store_false", help="UCB only")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = []
    for n in args.sizes:
        warm, cold, prop, fb_sample, fb_prop = [], [], [], [], []
        for r in range(args.repeats):
            X, Y = synthetic(n, r)
            prev, _ = fit_fpo_gp(make_fpo_gp(X[:-1], Y[:-1], LAYOUT, BOUNDS))
            t = time.perf_counter()
            model, ok = fit_fpo_gp(make_fpo_gp(X, Y, LAYOUT, BOUNDS), previous=prev)
            warm.append(time.perf_counter() - t)
            t = time.perf_counter()
            fit_fpo_gp(make_fpo_gp(X, Y, LAYOUT, BOUNDS))
            cold.append(time.perf_counter() - t)
            t = time.perf_counter()
            maximize_over_psi(ucb(model, 2.0), LAYOUT, BOUNDS, X[-1, 2:], seed=r)
            prop.append(time.perf_counter() - t)
            if args.fitbo:
                fam = fpo_kernel_family(LAYOUT)
                norm = Normalize(LAYOUT.dim, indices=LAYOUT.psi_cols, bounds=BOUNDS)
                norm.eval()
                def window(Xa, Ya):  # what BOSchedule hands FITBO: the last 100 points, y standardised on them
                    Xw, Yw = Xa[-100:], Ya[-100:].squeeze(-1)
                    return Xw, (Yw - Yw.mean()) / Yw.std()

                sampler = FITBOSampler(fam, 20, burn_in=300, warm_burn_in=10, max_points=100, seed=r)
                Xp, yp = window(X[:-1], Y[:-1])
                sampler.sample(norm(Xp), yp)
                Xw, yw = window(X, Y)
                t = time.perf_counter()
                samples = sampler.sample(norm(Xw), yw)
                fb_sample.append(time.perf_counter() - t)
                t = time.perf_counter()
                acq = FITBO(*build_g_model(Xw, yw, samples, fam, input_transform=norm))
                maximize_over_psi(acq, LAYOUT, BOUNDS, X[-1, 2:], seed=r)
                fb_prop.append(time.perf_counter() - t)
        med = lambda v: sorted(v)[len(v) // 2]  # noqa: E731
        rows.append({"n": n, "warm_fit_s": med(warm), "cold_fit_s": med(cold), "ucb_proposal_s": med(prop),
                     "bo_step_s": med(warm) + med(prop), "warm_over_cold": med(warm) / med(cold)})
        if args.fitbo:
            rows[-1].update(fitbo_sample_s=med(fb_sample), fitbo_proposal_s=med(fb_prop),
                            fitbo_step_s=med(fb_sample) + med(fb_prop))
        print(rows[-1], flush=True)
    md = ["| n points | UCB: warm refit (s) | UCB: cold fit (s) | UCB: proposal (s) | UCB: BO step (s) | "
          "FITBO: 20 chains × 10 steps (s) | FITBO: proposal (s) | FITBO: BO step (s) |",
          "|---|---|---|---|---|---|---|---|"]
    na = float("nan")
    md += [f"| {r['n']} | {r['warm_fit_s']:.2f} | {r['cold_fit_s']:.2f} | {r['ucb_proposal_s']:.2f} | "
           f"{r['bo_step_s']:.2f} | {r.get('fitbo_sample_s', na):.2f} | {r.get('fitbo_proposal_s', na):.2f} | "
           f"{r.get('fitbo_step_s', na):.2f} |" for r in rows]
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    cmd = shlex.join(["python", "benchmarks/bo_scaling.py", *(argv if argv is not None else sys.argv[1:])])
    (out / "bo_scaling.md").write_text("\n".join(md) + f"\n\nMedian of {args.repeats} repeats, {args.threads} "
                                       f"torch thread(s). Command: `{cmd}`\n")
    (out / "bo_scaling.json").write_text(json.dumps({"rows": rows, "command": cmd}, indent=2))
    print("\n".join(md))


if __name__ == "__main__":
    main()
