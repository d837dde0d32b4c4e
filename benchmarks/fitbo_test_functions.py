"""FITBO against BoTorch UCB and EI on Forrester (1-D), Branin (2-D) and Hartmann-6, with small noise.

    python benchmarks/fitbo_test_functions.py --seeds 10 --evaluations 50

All three maximise −f (the functions are minimisation problems). Each run
starts from 3 uniform random points (the FITBO reference code starts from 3), then proposes one point at a time until
`--evaluations`
points are observed; observations get Gaussian noise of std `--noise` times
the function's range. Reported, median and quartiles over seeds, two simple
regrets f(x̂) − f* (true values, so noise does not flatter): x̂ the best
observed point, and x̂ the recommendation, the maximiser of the posterior
mean of one BoTorch `SingleTaskGP` fitted to all 50 observations (the same
recommender for every method; information-based methods such as FITBO spend
evaluations on learning where the optimum is, and their papers score the
recommendation); and the median seconds per proposal (model fit + acquisition
optimisation). Writes benchmarks/results/fitbo_test_functions.{md,json}.

Runs go `--jobs` at a time, one process and `--threads` torch threads each.
Every finished run is appended to `<out>.runs.jsonl` and a rerun with the
same settings skips it, so an interrupted benchmark resumes; the table is
written once every requested run is present.

The methods share everything but the acquisition: inputs scaled to the unit
cube, outputs standardised. UCB and EI use BoTorch's `SingleTaskGP` with its
default priors, refitted each step; UCB has β = 4 (κ = 2, as FPO); EI is
`LogExpectedImprovement`. FITBO uses `FITBOSampler` (M chains, warm-started)
on an ARD SE kernel and the moment-matched `FITBO` acquisition; `fitbo` samples
with FITBO's linearised likelihood, `fitbo-warped` with the warped (orthant-normalised)
warped-GP likelihood (`warped_log_likelihood`).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch
from botorch.acquisition import LogExpectedImprovement, PosteriorMean, UpperConfidenceBound
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from botorch.optim import optimize_acqf
from botorch.test_functions import Branin, Hartmann
from gpytorch.mlls import ExactMarginalLogLikelihood

from torchrl_fpo.bo.fitbo import FITBO, FITBOSampler, ard_rbf_family, build_g_model

ROOT = Path(__file__).resolve().parents[1]


def forrester(x: torch.Tensor) -> torch.Tensor:
    """(6x − 2)² sin(12x − 4) on [0, 1]; minimum −6.02074 at x ≈ 0.75725."""
    x = x[..., 0]
    return (6 * x - 2) ** 2 * torch.sin(12 * x - 4)


def problems():
    branin, hartmann = Branin(), Hartmann(dim=6)
    return {
        "forrester": (forrester, torch.tensor([[0.0], [1.0]], dtype=torch.float64), -6.020740055767083, 22.0),
        "branin": (lambda x: branin(x), branin.bounds.to(torch.float64), branin.optimal_value, 300.0),
        "hartmann6": (lambda x: hartmann(x), hartmann.bounds.to(torch.float64), hartmann.optimal_value, 3.3),
    }


def propose(method: str, X01: torch.Tensor, y: torch.Tensor, state: dict, seed: int, restarts: int, raw: int):
    """One proposal in the unit cube from data (X01, y) (y to be maximised)."""
    d = X01.shape[-1]
    bounds = torch.stack([torch.zeros(d), torch.ones(d)]).to(torch.float64)
    ys = (y - y.mean()) / y.std()
    if method in ("ucb", "ei"):
        model = SingleTaskGP(X01, y.unsqueeze(-1), outcome_transform=Standardize(m=1))
        fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
        acq = UpperConfidenceBound(model, beta=4.0) if method == "ucb" else LogExpectedImprovement(model, y.max())
    else:
        fam = ard_rbf_family(d)
        if "sampler" not in state:
            state["sampler"] = FITBOSampler(
                fam,
                state["M"],
                burn_in=state["burn_in"],
                warm_burn_in=state["warm"],
                likelihood="warped" if method == "fitbo-warped" else "linearised",
                seed=seed,
            )
        samples = state["sampler"].sample(X01, ys)
        acq = FITBO(*build_g_model(X01, ys, samples, fam))
    cand, _ = optimize_acqf(
        acq, bounds=bounds, q=1, num_restarts=restarts, raw_samples=raw, options={"seed": seed, "maxiter": 200}
    )
    return cand.detach().reshape(1, d)


def run_one(name, method, seed, evaluations, noise_frac, args):
    f, bounds, f_star, f_range = problems()[name]
    d = bounds.shape[1]
    g = torch.Generator().manual_seed(1000 + seed)
    lo, hi = bounds[0], bounds[1]
    to_x = lambda u: lo + (hi - lo) * u  # noqa: E731
    noise = noise_frac * f_range

    def observe(u):
        fx = f(to_x(u))
        return -(fx + noise * torch.randn(fx.shape, generator=g, dtype=torch.float64)), fx

    U = torch.rand(3, d, generator=g, dtype=torch.float64)
    y, fx = observe(U)
    state = {"M": args.fitbo_samples, "burn_in": args.fitbo_burn_in, "warm": args.fitbo_warm_burn_in}
    times = []
    while U.shape[0] < evaluations:
        t = time.perf_counter()
        u = propose(method, U, y, state, seed * 1000 + U.shape[0], args.restarts, args.raw_samples)
        times.append(time.perf_counter() - t)
        yn, fn = observe(u)
        U, y, fx = torch.cat([U, u]), torch.cat([y, yn]), torch.cat([fx, fn])
    best = int(torch.argmax(y))  # the point a user would pick without a model: the best noisy observation
    u_rec = recommend(U, y, seed, args.restarts, args.raw_samples)
    return {
        "problem": name,
        "method": method,
        "seed": seed,
        "regret": float(fx[best] - f_star),
        "recommended_regret": float(f(to_x(u_rec)).reshape(()) - f_star),
        "best_true_regret": float(fx.min() - f_star),
        "seconds_per_proposal": float(np.median(times)),
    }


def recommend(X01: torch.Tensor, y: torch.Tensor, seed: int, restarts: int, raw: int) -> torch.Tensor:
    """The maximiser of the posterior mean of a GP fitted to all the data (the same for every method)."""
    d = X01.shape[-1]
    model = SingleTaskGP(X01, y.unsqueeze(-1), outcome_transform=Standardize(m=1))
    fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
    bounds = torch.stack([torch.zeros(d), torch.ones(d)]).to(torch.float64)
    cand, _ = optimize_acqf(
        PosteriorMean(model),
        bounds=bounds,
        q=1,
        num_restarts=restarts,
        raw_samples=raw,
        options={"seed": seed, "maxiter": 200},
    )
    return cand.detach().reshape(1, d)


METHODS = ("fitbo", "fitbo-warped", "ucb", "ei")
METRICS_VERSION = 2  # 2: the recommended point's regret is recorded too (cached rows of other versions rerun)
# a method's own version: cached rows of another version rerun (fitbo-warped 2: the likelihood normalised by the
# orthant probability)
METHOD_VERSIONS = {"fitbo-warped": 2}
SETTINGS = (
    "metrics_version",
    "evaluations",
    "noise",
    "restarts",
    "raw_samples",
    "fitbo_samples",
    "fitbo_burn_in",
    "fitbo_warm_burn_in",
    "threads",
)


def _worker(job):
    name, method, seed, args = job
    torch.set_num_threads(args.threads)
    return run_one(name, method, seed, args.evaluations, args.noise, args)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--problems", nargs="+", default=["forrester", "branin", "hartmann6"])
    p.add_argument("--methods", nargs="+", default=list(METHODS))
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--evaluations", type=int, default=50)
    p.add_argument("--noise", type=float, default=0.001, help="noise std as a fraction of the function's range")
    p.add_argument("--restarts", type=int, default=8)
    p.add_argument("--raw-samples", type=int, default=256)
    p.add_argument("--fitbo-samples", type=int, default=20)
    p.add_argument("--fitbo-burn-in", type=int, default=300)
    p.add_argument("--fitbo-warm-burn-in", type=int, default=20)
    p.add_argument("--threads", type=int, default=1, help="torch threads per run")
    p.add_argument("--jobs", type=int, default=1, help="runs in parallel (one process each)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fitbo_test_functions"))
    args = p.parse_args(argv)
    known = set(problems())
    for name in args.problems:
        if name not in known:
            p.error(f"--problems: unknown problem {name!r}; expected some of {sorted(known)}")
    for method in args.methods:
        if method not in METHODS:
            p.error(f"--methods: unknown method {method!r}; expected some of {sorted(METHODS)}")
    for flag in ("seeds", "jobs", "threads", "fitbo_samples", "restarts", "raw_samples"):
        if getattr(args, flag) < 1:
            p.error(f"--{flag.replace('_', '-')}: expected a positive integer, got {getattr(args, flag)}")
    if args.evaluations < 4:
        p.error(f"--evaluations: expected at least 4 (3 initial points and one proposal), got {args.evaluations}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cache = Path(f"{out}.runs.jsonl")
    settings = {k: getattr(args, k) for k in SETTINGS if k != "metrics_version"} | {"metrics_version": METRICS_VERSION}
    done = {}
    if cache.exists():
        for line in cache.read_text().splitlines():
            row = json.loads(line)
            if row.get("settings") == settings and row.get("method_version", 1) == METHOD_VERSIONS.get(
                row["method"], 1
            ):
                done[(row["problem"], row["method"], row["seed"])] = row
    wanted = [(n, m, s) for n in args.problems for m in args.methods for s in range(args.seeds)]
    todo = [(n, m, s, args) for (n, m, s) in wanted if (n, m, s) not in done]
    print(f"{len(wanted) - len(todo)} of {len(wanted)} runs already in {cache}", flush=True)
    start = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) if args.jobs > 1 else _Serial() as pool:
        for row in pool.map(_worker, todo):
            row["settings"] = settings
            row["method_version"] = METHOD_VERSIONS.get(row["method"], 1)
            with open(cache, "a") as fh:  # one line per finished run: an interrupted benchmark resumes
                fh.write(json.dumps(row) + "\n")
            done[(row["problem"], row["method"], row["seed"])] = row
            print({k: v for k, v in row.items() if k != "settings"}, flush=True)
    rows = [done[k] for k in wanted]
    table = [
        "| problem | method | regret of the best observation: Q1 / median / Q3 | "
        "regret of the recommendation: Q1 / median / Q3 | seconds per proposal (median) |",
        "|---|---|---|---|---|",
    ]
    quart = lambda v: " / ".join(f"{q:.3g}" for q in np.percentile(v, [25, 50, 75]))  # noqa: E731
    for name in args.problems:
        for method in args.methods:
            r = [x for x in rows if x["problem"] == name and x["method"] == method]
            sec = np.median([x["seconds_per_proposal"] for x in r])
            table.append(
                f"| {name} | {method} | {quart([x['regret'] for x in r])} | "
                f"{quart([x['recommended_regret'] for x in r])} | {sec:.2f} |"
            )
    cmd = shlex.join(["python", "benchmarks/fitbo_test_functions.py", *(argv if argv is not None else sys.argv[1:])])
    note = (
        f"\n{args.seeds} seeds, {args.evaluations} evaluations (3 initial), noise std {args.noise} × range, "
        f"{args.threads} torch thread(s) per run, {args.jobs} run(s) at a time on {os.cpu_count()} CPU(s); "
        f"this invocation ran {len(todo)} run(s) in {time.perf_counter() - start:.0f} s. Command: `{cmd}`\n"
    )
    Path(f"{out}.md").write_text("\n".join(table) + "\n" + note)
    Path(f"{out}.json").write_text(json.dumps({"rows": rows, "command": cmd, "args": vars(args)}, indent=2))
    print("\n".join(table) + note)


class _Serial:
    """`ProcessPoolExecutor`'s map in this process (for --jobs 1)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    @staticmethod
    def map(fn, items):
        return map(fn, items)


if __name__ == "__main__":
    main()
