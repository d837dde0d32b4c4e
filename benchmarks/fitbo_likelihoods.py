"""FITBO's likelihoods side by side: the orthant estimator's accuracy, the models' log-likelihoods, their cost.

    python benchmarks/fitbo_likelihoods.py

1. ``log P(g > 0)`` for g ~ N(0, K), K a squared-exponential Gram matrix on n
   equally spaced points in [0, 1] (+ 1e-3 on the diagonal), by
   :func:`~torchrl_fpo.bo.fitbo.log_orthant_probability` at its default (the
   likelihood's setting: Genz's order on 1,024 points), against a reference: Monte Carlo with 10⁶ draws
   (n ≤ 30, where at least 1,000 fall inside) or the same estimator with 65,536
   points (n = 100, and where Monte Carlo has too few), from short lengthscales to
   long ones.
2. On 8 standardised observations of sin(6x) + x/2 (x uniform on [0, 1], seed 0)
   and across lengthscales (σ² = 1, σ_n² = 1e-3, ξ = 0.5), the log-likelihood of
   the model with g of either sign (the sum over the 2⁸ sign patterns, brute
   force), of the positive-g model normalised by the orthant probability
   (``warped``), and of the positive root without the normalisation.
3. Seconds per evaluation for M = 20 hyperparameter samples on n = 100 points
   (FITBO's window), linearised against warped, medians of 5.
Writes ``<out>.md`` and ``<out>.json`` (default ``benchmarks/results/fitbo_likelihoods``).
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import shlex
import statistics
import sys
import time
from pathlib import Path

import torch

from torchrl_fpo.bo.fitbo import (
    KernelFamily,
    ard_rbf_family,
    linearised_log_likelihood,
    log_orthant_probability,
    sign_sum_log_likelihood,
    warped_log_likelihood,
)
from torchrl_fpo.runs import provenance

ROOT = Path(__file__).resolve().parents[1]

ORTHANT_POINTS = inspect.signature(log_orthant_probability).parameters["num_points"].default
LENGTHSCALES = (0.01, 0.02, 0.03, 0.05, 0.1, 0.3, 1.0, 3.0)


def _gram(n: int, ls: float) -> torch.Tensor:
    x = torch.linspace(0, 1, n, dtype=torch.float64)
    return torch.exp(-0.5 * (x[:, None] - x[None]) ** 2 / ls**2) + 1e-3 * torch.eye(n, dtype=torch.float64)


def orthant_accuracy(seed: int) -> list[dict]:
    torch.manual_seed(seed)
    rows = []
    for n in (8, 30, 100):
        for ls in LENGTHSCALES:
            K = _gram(n, ls)
            L = torch.linalg.cholesky(K)
            est = log_orthant_probability(L).item()
            hits = None
            if n <= 30:
                draws = torch.distributions.MultivariateNormal(torch.zeros(n, dtype=torch.float64), K).sample((10**6,))
                hits = int((draws > 0).all(-1).sum())
            if hits is not None and hits >= 1000:  # a relative error of at most ~3 %: 0.03 nats
                ref, how = math.log(hits / 10**6), f"Monte Carlo, 10⁶ draws ({hits} inside)"
            else:
                ref = log_orthant_probability(L, num_points=65536).item()
                how = "GHK, 65,536 points" + (
                    f" (Monte Carlo: {hits} of 10⁶ inside, too few)" if hits is not None else ""
                )
            rows.append({"n": n, "lengthscale": ls, "estimate": est, "reference": ref, "reference_kind": how})
    return rows


def likelihoods() -> list[dict]:
    g = torch.Generator().manual_seed(0)
    X = torch.rand(8, 1, generator=g, dtype=torch.float64)
    y = torch.sin(6 * X).squeeze(-1) + 0.5 * X.squeeze(-1)
    y = (y - y.mean()) / y.std()
    D = ard_rbf_family(1).distances(X)
    rows = []
    for ls in (0.003, 0.03, 0.1, 0.3, 1.0, 3.0, 30.0):
        z = torch.tensor([[math.log(ls), 0.0, math.log(1e-3), math.log(0.5)]], dtype=torch.float64)
        K = KernelFamily.gram(D, z[:, :1].exp(), z[:, 1].exp()) + 1e-3 * torch.eye(8, dtype=torch.float64)
        log_p = log_orthant_probability(torch.linalg.cholesky(K)).item()
        warped = warped_log_likelihood(z, D, y).item()
        rows.append(
            {
                "lengthscale": ls,
                "either_sign": sign_sum_log_likelihood(z, D, y).item(),
                "warped": warped,
                "positive_root_unnormalised": warped + log_p,
                "log_orthant_probability": log_p,
            }
        )
    return rows


def timing(repeats: int) -> dict:
    g = torch.Generator().manual_seed(1)
    X = torch.rand(100, 1, generator=g, dtype=torch.float64)
    y = torch.sin(6 * X).squeeze(-1)
    y = (y - y.mean()) / y.std()
    D = ard_rbf_family(1).distances(X)
    z = torch.tensor([[math.log(0.3), 0.0, math.log(1e-3), math.log(0.5)]], dtype=torch.float64).expand(20, 4)
    out = {}
    for name, fn in (("linearised", linearised_log_likelihood), ("warped", warped_log_likelihood)):
        fn(z, D, y)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn(z, D, y)
            times.append(time.perf_counter() - t)
        out[name] = statistics.median(times)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo references")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fitbo_likelihoods"))
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    torch.set_num_threads(1)
    acc, lik, tim = orthant_accuracy(args.seed), likelihoods(), timing(args.repeats)
    prov = provenance(ROOT)
    cmd = shlex.join(["python", "benchmarks/fitbo_likelihoods.py", *(argv if argv is not None else sys.argv[1:])])
    md = [
        "# FITBO likelihoods",
        "",
        f"Command: `{cmd}`",
        "",
        f"Commit {prov['git_commit']} (uncommitted changes: {prov['git_dirty']}), torch {prov['versions']['torch']}, "
        f"Python {prov['python']}, one torch thread.",
        "",
        f"## log P(g > 0): the estimator ({ORTHANT_POINTS:,} points) against a reference",
        "",
        "| n | lengthscale | estimate | reference | difference | reference by |",
        "|---|---|---|---|---|---|",
    ]
    md += [
        f"| {r['n']} | {r['lengthscale']} | {r['estimate']:.3f} | {r['reference']:.3f} | "
        f"{r['estimate'] - r['reference']:+.3f} | {r['reference_kind']} |"
        for r in acc
    ]
    md += [
        "",
        "## Log-likelihoods of 8 observations (σ² = 1, σ_n² = 1e-3, ξ = 0.5)",
        "",
        "| lengthscale | either sign (2⁸ patterns) | warped (positive g, normalised) | positive root, "
        "unnormalised | log P(g > 0) |",
        "|---|---|---|---|---|",
    ]
    md += [
        f"| {r['lengthscale']} | {r['either_sign']:.2f} | {r['warped']:.2f} | "
        f"{r['positive_root_unnormalised']:.2f} | {r['log_orthant_probability']:.3f} |"
        for r in lik
    ]
    md += [
        "",
        "## Seconds per evaluation (M = 20 samples, n = 100 points, median)",
        "",
        "| linearised | warped |",
        "|---|---|",
        f"| {tim['linearised']:.4f} | {tim['warped']:.4f} |",
        "",
    ]
    text = "\n".join(md)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(text)
    out.with_suffix(".json").write_text(
        json.dumps({"command": cmd, "provenance": prov, "orthant": acc, "likelihoods": lik, "seconds": tim}, indent=2)
    )
    print(text)


if __name__ == "__main__":
    main()
