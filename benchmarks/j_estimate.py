"""What the J estimate costs: ExpectedReturn's rollouts through TorchRL's ``env.step`` against its lean path.

    python benchmarks/j_estimate.py --tasks half_cheetah_sre ant_sre --rounds 11

For each task the run is built from the recipe's config (Naive, one torch thread), so the estimator is the one
training uses (its rollouts per θ value, horizon and env options). Each round times one estimate of J for the
initial policy both ways on the same estimate seed, in alternating order (A B, then B A): *env.step* is
``ExpectedReturn(lean=False)``, TorchRL's ``env.step`` and the policy module at every step, a TensorDict copied per
step and stacked at the end; *lean* steps the env through ``step_arrays`` and calls the policy's network directly,
gathering each entry's steps as tensors. The two estimates are compared in every round (the value, its error and
every rollout entry, bit for bit). Each round also times the bare physics of as many steps as the estimate
simulated (``benchmarks/collection.py``'s ``physics``: ``mj_step`` under random controls, no policy, one thread),
the floor under any rollout of the task on this CPU. Reported: the median seconds per estimate, the median of the
rounds' ratios (min-max) and the steps simulated per estimate. Writes ``<out>.md`` and ``<out>.json`` (default
``benchmarks/results/j_estimate``).
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import statistics
import sys
import time
from pathlib import Path

import torch
from collection import physics

from torchrl_fpo.runs import compose_train_config, provenance
from torchrl_fpo.runs.build import build

ROOT = Path(__file__).resolve().parents[1]
GYM_IDS = {"half_cheetah_sre": "HalfCheetah-v5", "ant_sre": "Ant-v5"}  # the physics under each MuJoCo task


def _timed(evaluator, actor, lean: bool, state: dict):
    evaluator.lean = lean
    evaluator.load_state_dict(state)
    t = time.perf_counter()
    result = evaluator(actor)
    return time.perf_counter() - t, result


def _same(a, b) -> bool:
    if (a.value, a.error, a.num_steps) != (b.value, b.error, b.num_steps):
        return False
    if set(a.rollouts.keys(True, True)) != set(b.rollouts.keys(True, True)):
        return False
    return all(torch.equal(a.rollouts.get(k), b.rollouts.get(k)) for k in a.rollouts.keys(True, True))


def measure(task: str, rounds: int) -> dict:
    cfg = compose_train_config(
        ROOT / "recipes" / "config", [f"env={task}", "method=naive", "threads=1", "progress=false"]
    )
    built = build(cfg)
    evaluator, actor = built.trainer.evaluator, built.actor
    try:
        state = evaluator.state_dict()
        _timed(evaluator, actor, True, state)  # warm-up: builds the rollout env
        _timed(evaluator, actor, False, state)
        step_s, lean_s, physics_s, same, steps = [], [], [], True, None
        for r in range(rounds):
            order = (False, True) if r % 2 == 0 else (True, False)
            out = {}
            for lean in order:
                out[lean] = _timed(evaluator, actor, lean, state)
            step_s.append(out[False][0])
            lean_s.append(out[True][0])
            same = same and _same(out[False][1], out[True][1])
            steps = out[True][1].num_steps
            if task in GYM_IDS:
                physics_s.append(steps / physics(GYM_IDS[task], steps))
            state = evaluator.state_dict()  # the next round: the next estimate seed
    finally:
        built.trainer.shutdown()
    ratios = [b / a for a, b in zip(step_s, lean_s)]
    return {
        "task": task,
        "rows": int(evaluator.m) * int(evaluator.variable.support.values.shape[0])
        if evaluator.variable.is_discrete
        else None,
        "horizon": int(cfg.env.horizon),
        "steps_per_estimate": steps,
        "rounds": rounds,
        "env_step_s": statistics.median(step_s),
        "lean_s": statistics.median(lean_s),
        "lean_over_env_step": statistics.median(ratios),
        "ratio_min": min(ratios),
        "ratio_max": max(ratios),
        "physics_s": statistics.median(physics_s) if physics_s else None,
        "identical_in_every_round": same,
    }


def to_markdown(results: list[dict], command: str, prov: dict) -> str:
    lines = [
        "# The J estimate: env.step against the lean rollouts",
        "",
        f"Command: `{command}`",
        "",
        f"Commit {prov['git_commit']} (uncommitted changes: {prov['git_dirty']}), torch "
        f"{prov['versions']['torch']}, torchrl {prov['versions']['torchrl']}, mujoco "
        f"{prov['versions']['mujoco']}, Python {prov['python']}, {prov['cpu_count']} CPUs ({prov['cpu']}), "
        "one torch thread.",
        "",
        "One estimate of J for the initial policy of a Naive run built from the recipe's config, both ways on the "
        "same estimate seed in each round (alternating order). *env.step*: TorchRL's `env.step` and the policy "
        "module every step; *lean*: `step_arrays` and the policy's network. Seconds: the median over rounds; "
        "*lean / env.step*: the median of the rounds' ratios (min-max). *Identical*: the value, its error and every "
        "rollout entry equal bit for bit in every round. *Bare physics*: `mj_step` for as many steps as the estimate "
        "simulated, no policy (the floor under any rollout here).",
        "",
        "| task | rows x horizon | steps per estimate | rounds | env.step (s) | lean (s) | lean / env.step "
        "| bare physics (s) | lean / physics | identical |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['task']} | {r['rows']} x {r['horizon']} | {r['steps_per_estimate']:,} | {r['rounds']} | "
            f"{r['env_step_s']:.3f} | {r['lean_s']:.3f} | {r['lean_over_env_step']:.3f} "
            f"({r['ratio_min']:.3f}-{r['ratio_max']:.3f}) | "
            + (f"{r['physics_s']:.3f} | {r['lean_s'] / r['physics_s']:.2f} | " if r["physics_s"] else "– | – | ")
            + f"{'yes' if r['identical_in_every_round'] else 'NO'} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["half_cheetah_sre", "ant_sre"])
    p.add_argument("--rounds", type=int, default=11, help="paired rounds per task (>= 1)")
    p.add_argument(
        "--out",
        default=str(ROOT / "benchmarks" / "results" / "j_estimate"),
        help="output prefix (writes <out>.md and <out>.json)",
    )
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error(f"--rounds must be >= 1, got {args.rounds}")
    results = []
    for task in args.tasks:
        r = measure(task, args.rounds)
        print(json.dumps(r), flush=True)
        results.append(r)
    command = shlex.join(["python", "benchmarks/j_estimate.py", *(argv if argv is not None else sys.argv[1:])])
    prov = provenance(ROOT)
    md = to_markdown(results, command, prov)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(md)
    out.with_suffix(".json").write_text(
        json.dumps(
            {"command": command, "provenance": prov, "platform": platform.platform(), "results": results}, indent=2
        )
    )
    print(md)


if __name__ == "__main__":
    main()
