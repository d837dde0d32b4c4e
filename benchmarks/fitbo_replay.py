"""FITBO's orthant normaliser at the hyperparameters recorded runs visit, and what its estimator changes in the
proposals.

    python benchmarks/fitbo_replay.py [--runs RUN_DIR ...] [--states 100 300 499] [--steps 20] [--points N]

The warped likelihood divides by P(g > 0), estimated by GHK on fixed QMC
points. This replays FPO-FITBO runs recorded with the variables in their
natural order on 256 points (their ``bo_data.pt``: every ψ, context and J). At
each state t (the first t observations, FITBO's window of the last 100 of them,
the context of the run's t-th proposal):

1. the M = 20 chains start at the run's recorded posterior medians at t (the
   chains themselves are not recorded) and take ``--steps`` elliptical-slice
   steps, under the recorded estimator and under Genz's order on ``--points``
   points, each with two sampler seeds;
2. each of the four sample sets builds FITBO's acquisition and proposes ψ (the
   run's own search and settings, one fixed search seed);
3. the distances between the proposals, ψ scaled to [0, 1] by its bounds: the
   two estimators at the same seed, against the two seeds under one estimator
   (the sampler's own variability, which a change must exceed to matter);
4. the accuracy at the visited hyperparameters: for the samples of the Genz
   chains, each estimator (natural order or Genz's, 256 to 2,048 points) at
   8 scramblings of its points against Genz's order on 65,536 points (4 other scramblings of 16,384).

Writes ``<out>.md`` and ``<out>.json`` (default ``benchmarks/results/fitbo_replay``).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import functools
import inspect
import json
import math
import shlex
import statistics
import sys
import time
from pathlib import Path

import torch
import yaml
from botorch.models.transforms.input import Normalize

from torchrl_fpo.bo.fitbo import KernelFamily, likelihoods
from torchrl_fpo.bo.fitbo.samples import FITBOSamples
from torchrl_fpo.bo.model import FPOInputs
from torchrl_fpo.bo.proposal import search_psi
from torchrl_fpo.bo.surrogates import FITBOSurrogate
from torchrl_fpo.envs.registry import ENV_REGISTRY
from torchrl_fpo.runs import load_bo_data, provenance

ROOT = Path(__file__).resolve().parents[1]

DEFAULT_RUNS = [
    f"experiments/cliff_walker_fitbo/runs/{m}/seed{s}"
    for m, seeds in (("fpo_fitbo_s", (9,)), ("fpo_fitbo_a", (6, 7, 8, 9)))
    for s in seeds
]
ORDERS = ("natural", "genz")
REFERENCE_POINTS = 16384
REFERENCE_SCRAMBLINGS = 4  # the reference: Genz's order on 4 scramblings of 16,384 points (65,536 in all)
_ORTHANT = likelihoods.log_orthant_probability


ESTIMATORS = (("natural", 256), ("genz", 256), ("genz", 512), ("genz", 1024), ("genz", 2048))
ACCURACY_SEEDS = 8


@contextlib.contextmanager
def orthant_estimator(order: str, num_points: int):
    """The warped likelihood with its normaliser in ``order`` on ``num_points`` points while inside."""
    likelihoods.log_orthant_probability = functools.partial(_ORTHANT, order=order, num_points=num_points)
    try:
        yield
    finally:
        likelihoods.log_orthant_probability = _ORTHANT


def _run_settings(run: Path) -> tuple[dict, dict]:
    """The run's config (YAML, data) and its metrics rows keyed by ``bo_points``."""
    config = yaml.safe_load((run / "config.yaml").read_text())
    with open(run / "metrics.csv", newline="") as f:
        rows = {int(float(r["bo_points"])): r for r in csv.DictReader(f) if r.get("bo_points") not in (None, "", "nan")}
    return config, rows


def _start(row: dict, psi_names: list[str], num_ls: int, M: int) -> torch.Tensor:
    """M copies of the recorded posterior medians as flat log-hyperparameters."""
    ls = [float(row[f"fitbo_ls_{n}"]) for n in psi_names] + [float(row["fitbo_ls_iteration"])]
    ls += (
        [float(row["fitbo_ls_fingerprint"])]
        if num_ls == len(ls) + 1
        else [float(row[f"fitbo_ls_fingerprint_{i}"]) for i in range(num_ls - len(ls))]
    )
    z = [math.log(v) for v in ls] + [math.log(float(row[k])) for k in ("fitbo_outputscale", "fitbo_noise", "fitbo_xi")]
    return torch.tensor(z, dtype=torch.float64).expand(M, -1).clone()


def _window(X, Y, layout, bounds, max_points):
    """FITBO's window, its standardised outputs and the ψ normalisation (as the surrogate builds them)."""
    if max_points is not None and X.shape[0] > max_points:
        X, Y = X[-max_points:], Y[-max_points:]
    y = (Y - Y.mean()) / Y.std()
    normalize = Normalize(layout.dim, indices=layout.psi_cols, bounds=bounds.to(torch.float64))
    normalize.eval()
    return X, y, normalize


def accuracy(L: torch.Tensor) -> dict:
    """Each estimator's error on the factors ``L`` over :data:`ACCURACY_SEEDS` scramblings (seeds 0–7), against
    Genz's order on :data:`REFERENCE_SCRAMBLINGS` other scramblings of :data:`REFERENCE_POINTS` points (and that
    reference's own precision: the largest disagreement between its two halves)."""
    parts = torch.stack(
        [
            torch.cat(
                [_ORTHANT(L[i : i + 5], num_points=REFERENCE_POINTS, seed=100 + k) for i in range(0, L.shape[0], 5)]
            )
            for k in range(REFERENCE_SCRAMBLINGS)
        ]
    )
    ref = torch.logsumexp(parts, 0) - math.log(REFERENCE_SCRAMBLINGS)  # the mean over all their points
    half = REFERENCE_SCRAMBLINGS // 2
    halves = [torch.logsumexp(parts[:half], 0), torch.logsumexp(parts[half:], 0)]
    out = {"samples": L.shape[0], "reference_disagreement": float((halves[0] - halves[1]).abs().max())}
    for order, points in ESTIMATORS:
        err = torch.stack([_ORTHANT(L, num_points=points, order=order, seed=k) - ref for k in range(ACCURACY_SEEDS)])
        out[f"{order}/{points}"] = {
            "bias": float(err.mean()),
            "rms": float(err.pow(2).mean().sqrt()),
            "largest": float(err.abs().max()),
            "seed0_spread": float(err[0].max() - err[0].min()),
        }
    return out


def replay_state(run: Path, t: int, steps: int, points: int, search_seed: int = 0) -> dict:
    """The four proposals at state ``t`` of ``run`` (natural order on 256 points, as recorded, and Genz's order on
    ``points``; two sampler seeds each) and the estimators' accuracy at the Genz chains' samples."""
    config, rows = _run_settings(run)
    data = load_bo_data(run)
    if data is None:
        raise ValueError(f"{run}: no recorded GP data (bo_data.pt or a checkpoint)")
    X, Y, layout = data["X"], data["Y"], FPOInputs(*data["layout"])
    if not 1 < t < X.shape[0]:
        raise ValueError(f"--states: {t} is not inside the run's 2..{X.shape[0] - 1} observations ({run})")
    if t not in rows:
        raise ValueError(f"{run}: metrics.csv has no row with bo_points = {t}")
    spec = ENV_REGISTRY[config["env"]["name"]]
    variable = spec.make_variable(**{**spec.defaults, **config["env"]["options"]})
    schedule = config["method"]["schedule"]
    opts = {k: v for k, v in schedule["surrogate"].items() if k != "_target_"}
    if opts.get("likelihood") != "warped":
        raise ValueError(
            f"{run}: its FITBO likelihood is {opts.get('likelihood')!r}; only the warped one has the orthant normaliser"
        )
    base_seed = int(opts.pop("seed") if opts.get("seed") is not None else config["seed"])
    opts.pop("seed", None)
    out = {"run": str(run), "t": t, "recorded_psi": X[t, : layout.psi_dim].tolist(), "variants": {}}
    Xw, y, normalize = _window(X[:t], Y[:t], layout, variable.psi_bounds, opts["max_points"])
    lo, hi = variable.psi_bounds[0].to(torch.float64), variable.psi_bounds[1].to(torch.float64)
    for name, order, n_points in (("natural", "natural", 256), ("genz", "genz", points)):
        for k, seed in enumerate((base_seed, base_seed + 1000)):
            sur = FITBOSurrogate(**{**opts, "warm_burn_in": steps, "seed": seed})
            sampler = sur._new_sampler(layout)
            sampler.state = _start(rows[t], variable.psi_names, sampler.family.num_lengthscales, sampler.M)
            sur._sampler = sampler
            t0 = time.perf_counter()
            with orthant_estimator(order, n_points):
                sur.fit(X[:t], Y[:t].unsqueeze(-1), layout, variable.psi_bounds, variable.psi_names)
            psi, value = search_psi(
                schedule["psi_search"],
                sur.acquisition(),
                layout,
                variable.psi_bounds,
                X[t, layout.psi_dim :],
                num_restarts=schedule["num_restarts"],
                raw_samples=schedule["raw_samples"],
                seed=search_seed,
                maxiter=schedule.get("maxiter", 200),
            )
            s = FITBOSamples.from_flat(sampler.state)
            out["variants"][f"{name}/{k}"] = {
                "psi": psi.tolist(),
                "psi_unit": ((psi - lo) / (hi - lo)).tolist(),
                "acq_value": value,
                "median_lengthscales": s.log_lengthscales.exp().median(0).values.tolist(),
                "seconds": time.perf_counter() - t0,
                "chains": sampler.state,
            }
    v = out["variants"]

    def dist(a, b):
        return float(torch.linalg.vector_norm(torch.tensor(v[a]["psi_unit"]) - torch.tensor(v[b]["psi_unit"])))

    out["distance"] = {
        "orders, seed 0": dist("natural/0", "genz/0"),
        "orders, seed 1": dist("natural/1", "genz/1"),
        "seeds, natural": dist("natural/0", "natural/1"),
        "seeds, genz": dist("genz/0", "genz/1"),
    }
    # the estimators at the hyperparameters the Genz chains visit
    s = FITBOSamples.from_flat(v["genz/0"]["chains"])
    D = FITBOSurrogate(**opts)._new_sampler(layout).family.distances(normalize(Xw))
    K = KernelFamily.gram(D, s.log_lengthscales.exp(), s.log_outputscale.exp())
    K.diagonal(dim1=-2, dim2=-1).add_(s.log_noise.exp()[:, None])
    L, info = torch.linalg.cholesky_ex(K)
    out["accuracy"] = accuracy(L[info == 0])
    for var in v.values():
        del var["chains"]
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", nargs="+", default=DEFAULT_RUNS, help="FPO-FITBO run folders with bo_data.pt")
    p.add_argument(
        "--states", nargs="+", type=int, default=[100, 300, 499], help="observations t at which to replay the proposal"
    )
    p.add_argument("--steps", type=int, default=20, help="elliptical-slice steps from the recorded medians")
    p.add_argument(
        "--points",
        type=int,
        default=inspect.signature(_ORTHANT).parameters["num_points"].default,
        help="QMC points of the Genz-order normaliser the proposals use (default: the library's)",
    )
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fitbo_replay"))
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error(f"--steps must be >= 1, got {args.steps}")
    if args.points < 1:
        p.error(f"--points must be >= 1, got {args.points}")
    torch.set_num_threads(1)
    results = []
    for run in args.runs:
        for t in args.states:
            t0 = time.perf_counter()
            r = replay_state(ROOT / run if not Path(run).is_absolute() else Path(run), t, args.steps, args.points)
            r["run"] = run
            results.append(r)
            print(f"{run} t={t}: {json.dumps(r['distance'])} {time.perf_counter() - t0:.0f} s", flush=True)
    prov = provenance(ROOT)
    cmd = shlex.join(["python", "benchmarks/fitbo_replay.py", *(argv if argv is not None else sys.argv[1:])])
    md = [
        "# FITBO's proposals with the orthant normaliser in Genz's order and in the natural one",
        "",
        f"Command: `{cmd}`",
        "",
        f"Commit {prov['git_commit']} (uncommitted changes: {prov['git_dirty']}), torch {prov['versions']['torch']}, "
        f"Python {prov['python']}, one torch thread.",
        "",
        f"Recorded FPO-FITBO runs (warped likelihood, recorded with the natural order on 256 points); at each state t "
        f"the 20 chains start at the run's posterior medians and take {args.steps} elliptical-slice steps under each "
        f"normaliser (natural order on 256 points; Genz's on {args.points}) with two sampler seeds; each sample set "
        "proposes ψ by the run's own search. Distances are between "
        "proposals, ψ scaled to [0, 1]² by its bounds (the diagonal is 1.41).",
        "",
        "## Proposals",
        "",
        "| run | t | recorded ψ | natural, seed 0 | Genz, seed 0 | natural, seed 1 | Genz, seed 1 | "
        "orders (seed 0 / 1) | seeds (natural / Genz) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def fmt(psi):
        return "(" + ", ".join(f"{x:.2f}" for x in psi) + ")"

    for r in results:
        v, d = r["variants"], r["distance"]
        md.append(
            f"| `{r['run']}` | {r['t']} | {fmt(r['recorded_psi'])} | {fmt(v['natural/0']['psi'])} | "
            f"{fmt(v['genz/0']['psi'])} | {fmt(v['natural/1']['psi'])} | {fmt(v['genz/1']['psi'])} | "
            f"{d['orders, seed 0']:.2f} / {d['orders, seed 1']:.2f} | "
            f"{d['seeds, natural']:.2f} / {d['seeds, genz']:.2f} |"
        )
    between = [r["distance"][k] for r in results for k in ("orders, seed 0", "orders, seed 1")]
    within = [r["distance"][k] for r in results for k in ("seeds, natural", "seeds, genz")]
    summary = {
        "orders_median": statistics.median(between),
        "seeds_median": statistics.median(within),
        "orders_mean": statistics.fmean(between),
        "seeds_mean": statistics.fmean(within),
    }
    md += [
        "",
        f"Over the {len(results)} states: between the normalisers (same seed) the proposals lie a median "
        f"{summary['orders_median']:.2f} apart (mean {summary['orders_mean']:.2f}); between the sampler's two "
        f"seeds (same normaliser) a median {summary['seeds_median']:.2f} (mean {summary['seeds_mean']:.2f}).",
        "",
        "## Median sampled lengthscales (ψ…, iteration, fingerprint)",
        "",
        "| run | t | natural, seed 0 | Genz, seed 0 | natural, seed 1 | Genz, seed 1 |",
        "|---|---|---|---|---|---|",
    ]

    def fls(x):
        return ", ".join(f"{a:.3g}" for a in x)

    for r in results:
        v = r["variants"]
        md.append(
            f"| `{r['run']}` | {r['t']} | "
            + " | ".join(fls(v[k]["median_lengthscales"]) for k in ("natural/0", "genz/0", "natural/1", "genz/1"))
            + " |"
        )
    md += [
        "",
        "## The estimators at the visited hyperparameters",
        "",
        f"At each state, the 20 samples of the Genz chains (seed 0); each estimator at {ACCURACY_SEEDS} scramblings of "
        f"its points against Genz's order on {REFERENCE_SCRAMBLINGS} other scramblings of {REFERENCE_POINTS:,} "
        "points (nats; *bias*: the mean error, *RMS*: its root mean square, *largest*: the largest |error| over "
        "samples and scramblings; *reference*: the largest disagreement between the reference's two halves).",
        "",
        "| run | t | reference | " + " | ".join(f"{o}, {n}: bias / RMS / largest" for o, n in ESTIMATORS) + " |",
        "|---|---|---|" + "---|" * len(ESTIMATORS),
    ]
    for r in results:
        a = r["accuracy"]
        md.append(
            f"| `{r['run']}` | {r['t']} | {a['reference_disagreement']:.3f} | "
            + " | ".join(
                f"{a[f'{o}/{n}']['bias']:+.3f} / {a[f'{o}/{n}']['rms']:.3f} / {a[f'{o}/{n}']['largest']:.3f}"
                for o, n in ESTIMATORS
            )
            + " |"
        )
    worst = {f"{o}/{n}": max(r["accuracy"][f"{o}/{n}"]["rms"] for r in results) for o, n in ESTIMATORS}
    summary["worst_rms"] = worst
    md += [
        "",
        "Largest RMS error over the states: "
        + ", ".join(f"{k.replace('/', ', ')} points {v:.3f}" for k, v in worst.items())
        + ".",
    ]
    md.append("")
    text = "\n".join(md)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(text)
    out.with_suffix(".json").write_text(
        json.dumps({"command": cmd, "provenance": prov, "summary": summary, "states": results}, indent=2)
    )
    print(text)


if __name__ == "__main__":
    main()
