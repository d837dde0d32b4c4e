"""What refitting FPO-UCB's GP hyperparameters only every k-th iteration does to its proposals, on a recorded run.

    python benchmarks/bo_refit.py --data tests/data/bo_half_cheetah_sre.pt --starts 100 500 900 --span 40

For each start n₀ the GP of the recorded run (``benchmarks/bo_record.py``) is replayed over iterations
n₀ + 1 … n₀ + span as ``UCBSurrogate`` does it with ``refit_every=1``: each iteration's hyperparameters
fitted by maximum marginal likelihood on the most recent ``--fit-window`` points, warm-started from the
previous iteration's (the chain starts from the recorded hyperparameters). Against that reference, with
``refit_every = k``, iteration n keeps the hyperparameters of the last refit (the GP still conditions on
all n points). At each iteration both propose ψ at the recorded context of that iteration (the same seed);
reported: how often the two ψ agree (within 1e-3 of the ψ box), and the reference acquisition's value lost
by the stale choice, α(ψ_ref) − α(ψ_stale) over the standard deviation of the recorded J (0: the same
value). And the mean refit time per iteration of each schedule. Writes ``<out>.md`` and ``<out>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import sys
import time
from pathlib import Path

import torch

from torchrl_fpo.bo.model import FPOInputs, fit_fpo_gp, make_fpo_gp, warm_start
from torchrl_fpo.bo.proposal import maximize_over_psi, ucb
from torchrl_fpo.runs import provenance

ROOT = Path(__file__).resolve().parents[1]


def replay(data: dict, start: int, span: int, ks: list[int], window: int) -> dict:
    layout = FPOInputs(*[int(v) for v in data["layout"]])
    X, Y, bounds = data["X"], data["Y"].reshape(-1, 1), data["psi_bounds"]
    model = make_fpo_gp(X[:start], Y[:start], layout, bounds)
    model.load_state_dict(data["gp"], strict=False)
    model.eval()
    fresh, fit_s, prev = {}, [], model
    for n in range(start + 1, start + span + 1):
        t = time.perf_counter()
        m, _ = fit_fpo_gp(make_fpo_gp(X[:n], Y[:n], layout, bounds), previous=prev, max_points=window)
        fit_s.append(time.perf_counter() - t)
        m.train()
        m.eval()  # as UCBSurrogate.fit leaves it
        fresh[n] = prev = m
    std = float(Y[: start + span].std())
    width = float((bounds[1] - bounds[0]).max())
    out = {"start": start, "span": span, "refit_s": statistics.mean(fit_s), "k": {}}
    for k in ks:
        same, lost, keep_s = 0, [], []
        for n in range(start + 1, start + span + 1):
            last = n - (n - start - 1) % k  # the last refit at or before n
            if last == n:
                stale = fresh[n]
            else:
                t = time.perf_counter()
                stale = make_fpo_gp(X[:n], Y[:n], layout, bounds)
                warm_start(stale, fresh[last])
                stale.eval()
                keep_s.append(time.perf_counter() - t)
            ctx = X[min(n, X.shape[0] - 1), layout.psi_dim :]
            acq = ucb(fresh[n], 2.0)
            p_ref, v_ref = maximize_over_psi(acq, layout, bounds, ctx, seed=n)
            p_stale, _ = maximize_over_psi(ucb(stale, 2.0), layout, bounds, ctx, seed=n)
            with torch.no_grad():
                v_stale = float(acq(torch.cat([p_stale, ctx]).reshape(1, 1, -1)))
            same += bool((p_ref - p_stale).abs().max() <= 1e-3 * width)
            lost.append(max(v_ref - v_stale, 0.0) / std)
        refits = len(range(start + 1, start + span + 1, k))
        out["k"][k] = {
            "same_psi": same,
            "of": span,
            "max_lost": max(lost),
            "median_lost": statistics.median(lost),
            "refit_s_per_iteration": (refits * out["refit_s"] + sum(keep_s)) / span,
        }
        print(json.dumps({"start": start, "k": k, **out["k"][k]}), flush=True)
    return out


def to_markdown(res: list[dict], data: dict, command: str, prov: dict, load: tuple[float, float]) -> str:
    lines = [
        "# Refitting FPO-UCB's hyperparameters every k-th iteration: proposals on a recorded run",
        "",
        f"Command: `{command}`  ",
        f"Commit {prov.get('git_commit', '?')}"
        f"{' (dirty tree)' if prov.get('git_dirty') else ''}; botorch {prov['versions'].get('botorch')}, "
        f"gpytorch {prov['versions'].get('gpytorch')}; {prov.get('cpu_count')} CPUs; load average "
        f"{load[0]:.1f} at the start, {load[1]:.1f} at the end.",
        "",
        f"Recorded run: {data['source']}. Against a refit every iteration (the reference): how often the "
        "proposed ψ is the same, and the reference UCB lost by the stale choice in units of std(J) (max and "
        "median over the iterations); the refit time per iteration of each schedule.",
        "",
        "| iterations | k | same ψ | UCB lost, max | UCB lost, median | refit s / iteration (k = 1: s) |",
        "|---|---|---|---|---|---|",
    ]
    for r in res:
        span = f"{r['start'] + 1}–{r['start'] + r['span']}"
        lines.append(f"| {span} | 1 | — | — | — | {r['refit_s']:.3f} |")
        for k, v in r["k"].items():
            lines.append(
                f"| {span} | {k} | {v['same_psi']} / {v['of']} | {v['max_lost']:.2g} | {v['median_lost']:.2g} | "
                f"{v['refit_s_per_iteration']:.3f} |"
            )
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=ROOT / "tests" / "data" / "bo_half_cheetah_sre.pt")
    p.add_argument("--starts", type=int, nargs="+", default=[100, 500, 900])
    p.add_argument("--span", type=int, default=40)
    p.add_argument("--ks", type=int, nargs="+", default=[2, 4, 8])
    p.add_argument("--fit-window", type=int, default=200, help="ucb_fit_max_points of the recorded task")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bo_refit"))
    args = p.parse_args(argv)
    data = torch.load(args.data, weights_only=True)
    n = data["X"].shape[0]
    for s in args.starts:
        if not 1 <= s or s + args.span > n:
            p.error(f"--starts must leave --span ({args.span}) recorded points after each start (n = {n}), got {s}")
    if min(args.ks) < 2 or args.span < 1 or args.fit_window < 2:
        p.error("--ks must be >= 2, --span >= 1, --fit-window >= 2")
    torch.set_num_threads(1)
    load0 = os.getloadavg()[0]
    prov = provenance(ROOT)  # the tree as the measurement starts
    res = [replay(data, s, args.span, args.ks, args.fit_window) for s in args.starts]
    load = (load0, os.getloadavg()[0])
    command = shlex.join(["python", "benchmarks/bo_refit.py", *(argv if argv is not None else sys.argv[1:])])
    md = to_markdown(res, data, command, prov, load)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(md)
    out.with_suffix(".json").write_text(
        json.dumps(
            {"command": command, "provenance": prov, "load_average": load, "source": data["source"], "results": res},
            indent=2,
        )
    )
    print(md)
    return res


if __name__ == "__main__":
    main()
