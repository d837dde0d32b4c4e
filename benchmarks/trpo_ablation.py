"""The TRPO ablation on the standard MuJoCo tasks: which of the changes over rllab's settings pay.

Each arm is a set of Hydra overrides of ``recipes/train.py env=<task> method=naive`` (the default
``optimizer`` and ``model`` groups unless the arm says otherwise); every arm runs the same seeds at the same step
budget.
The score of a run is its final return with the deterministic policy (the mean action) over 10
episodes (``final_J_mean_action``), its stochastic counterpart ``final_J`` beside it. Runs already
finished are kept; an unfinished run resumes from its checkpoint.

    python benchmarks/trpo_ablation.py --task half_cheetah --arms default rllab --seeds 0 --jobs 2

writes ``benchmarks/results/trpo_ablation/<task>/<arm>/seed<k>/`` (run folders) and
``benchmarks/results/trpo_ablation_<task>.md`` (the table over all runs present, with the command).
The arms are tried on the standard tasks only, never on the SRE tasks or on the cliff walker; the
first round (one seed each) picked which arms got more seeds and which combinations were added.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from torchrl_fpo.runs import provenance

ROOT = Path(__file__).resolve().parents[1]

# arm -> (overrides of the default optimizer and model groups, what it changes). The first round ran before the
# default's initial log-std became −1 (it was 0): those arms name init_log_std=0 explicitly, so every row reads as
# what ran.
L0 = ["model.init_log_std=0.0"]
ARMS: dict[str, tuple[list[str], str]] = {
    "default": ([], "the default trpo group (initial log-std −1)"),
    "rllab": (
        ["optimizer=trpo_rllab", "model=rllab"],
        "the rllab preset (no normalisation, λ = 1, bootstrap at the horizon where rllab used zero, no time, "
        "log-std 0)",
    ),
    "log_std_0": (L0, "initial log-std 0"),
    "no_time_log_std_-1": (
        ["model.critic_time=false", "optimizer.bootstrap_truncated=true"],
        "the critic does not see time and the horizon bootstraps",
    ),
    "no_obs_norm": (["model.obs_norm=false", *L0], "log-std 0, without observation normalisation"),
    "no_time": (
        ["model.critic_time=false", "optimizer.bootstrap_truncated=true", *L0],
        "log-std 0, the critic does not see time and the horizon bootstraps",
    ),
    "lambda_0.97": (["optimizer.lmbda=0.97", *L0], "log-std 0, GAE λ 0.97"),
    "lambda_1": (["optimizer.lmbda=1.0", *L0], "log-std 0, GAE λ 1"),
    "batch_2000": (
        ["batch_size=2000", "num_envs=2", "iterations=500", *L0],
        "log-std 0, 2,000 steps per batch (500 iterations)",
    ),
    "batch_10000": (
        ["batch_size=10000", "num_envs=10", "iterations=100", *L0],
        "log-std 0, 10,000 steps per batch (100 iterations)",
    ),
    "critic_20ep": (["optimizer.critic_epochs=20", *L0], "log-std 0, 20 critic epochs"),
    "critic_lr_3e-4": (["optimizer.critic_lr=0.0003", *L0], "log-std 0, critic learning rate 3e-4"),
    "log_std_-0.5": (["model.init_log_std=-0.5"], "initial log-std −0.5"),
    "cg_damping_0.01": (["optimizer.cg_damping=0.01"], "CG damping 0.01"),
    "max_kl_0.02": (["optimizer.max_kl=0.02", *L0], "log-std 0, trust region δ 0.02"),
    "max_kl_0.04": (["optimizer.max_kl=0.04", *L0], "log-std 0, trust region δ 0.04"),
    "max_kl_0.02_no_time": (
        ["optimizer.max_kl=0.02", "model.critic_time=false", "optimizer.bootstrap_truncated=true", *L0],
        "log-std 0, δ 0.02, and the critic does not see time (the horizon bootstraps)",
    ),
    "tanh_64": (
        [
            "env.policy.hidden=[64,64]",
            "env.policy.activation=tanh",
            "env.critic.hidden=[64,64]",
            "env.critic.activation=tanh",
            *L0,
        ],
        "log-std 0, 64×64 tanh networks",
    ),
}
FINAL = ["final_eval.rollouts_per_node=10"]  # 10 evaluation episodes, stochastic and mean action


def run_dir(out: Path, task: str, arm: str, seed: int) -> Path:
    return out / task / arm / f"seed{seed}"


def launch(out: Path, task: str, arm: str, seed: int, extra: list[str]) -> str:
    d = run_dir(out, task, arm, seed)
    summary = d / "summary.json"
    if summary.exists():
        return f"skip {d} (finished)"
    d.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        f"env={task}",
        "method=naive",
        f"seed={seed}",
        f"output_dir={d}",
        "progress=false",
        "threads=1",
        *FINAL,
        *ARMS[arm][0],
        *extra,
    ]
    env = {**os.environ, "TORCHRL_FPO_PARENT_PID": str(os.getpid())}
    t = time.perf_counter()
    with open(d / "stdout.txt", "a") as log:
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=env)
    if rc != 0:
        raise RuntimeError(f"run failed ({rc}): {shlex.join(cmd)}; see {d / 'stdout.txt'}")
    return f"done {d} in {time.perf_counter() - t:.0f} s"


def report(out: Path, task: str, commands: list[str]) -> str:
    rows = []
    for arm, (overrides, what) in ARMS.items():
        runs = sorted((out / task / arm).glob("seed*/summary.json"))
        if not runs:
            continue
        s = [json.loads(p.read_text()) for p in runs]
        det = np.array([x["final_J_mean_action"] for x in s])
        sto = np.array([x["final_J"] for x in s])
        wall = np.array([x["train_wall_s"] for x in s])
        steps = np.array([x["env_steps"] for x in s])
        rows.append(
            f"| {arm} | {what} | {len(s)} | {np.median(det):.0f} | "
            f"{', '.join(f'{v:.0f}' for v in det)} | {np.median(sto):.0f} | {np.median(steps) / 1e6:.2f} | "
            f"{np.median(wall):.0f} |"
        )
    prov = provenance(ROOT)
    text = "\n".join(
        [
            f"# TRPO ablation on `{task}`",
            "",
            f"Generated by `python benchmarks/trpo_ablation.py --task {task} --report-only` at commit "
            f"`{prov['git_commit']}` ({prov['cpu']}; torch {prov['versions']['torch']}, mujoco "
            f"{prov['versions']['mujoco']}) "
            f"from the run folders under `{out.name}/{task}/`, each with its own `summary.json` (commit, "
            "versions). Each run: "
            f"`recipes/train.py env={task} method=naive` with the arm's overrides, one torch thread, two runs "
            "at a time. "
            "*Deterministic*: the final policy's mean action over 10 episodes; *stochastic*: the policy as trained, "
            "10 episodes. Env steps: 200 iterations of whole-episode batches of at least 5,000 steps (Ant's early "
            "terminations make its batches longer).",
            "",
            "The runs were made by:",
            "",
            "```bash",
            *commands,
            "```",
            "",
            "| arm | change | seeds | deterministic (median) | per seed | stochastic (median) | env steps (M) "
            "| train s |",
            "|---|---|---|---|---|---|---|---|",
            *rows,
            "",
        ]
    )
    unfinished = sorted(
        f"{d.parent.name} {d.name}"
        for d in (out / task).glob("*/seed*")
        if d.is_dir() and not (d / "summary.json").exists()
    )
    if unfinished:
        text += "Unfinished runs (not in the table): " + ", ".join(unfinished) + ".\n"
    return text


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=["half_cheetah", "ant"], required=True)
    p.add_argument("--arms", nargs="+", default=["default", "rllab"], choices=sorted(ARMS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "trpo_ablation"))
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--extra", nargs="*", default=[], help="more overrides for every run (e.g. iterations=20)")
    args = p.parse_args(argv)
    if args.jobs < 1:
        p.error(f"--jobs must be >= 1, got {args.jobs}")
    out = Path(args.out)
    if not args.report_only:
        grid = [(a, s) for s in args.seeds for a in args.arms]
        with ThreadPoolExecutor(args.jobs) as pool:
            for msg in pool.map(lambda x: launch(out, args.task, x[0], x[1], args.extra), grid):
                print(msg, flush=True)
    log = out / args.task / "command.txt"
    commands = log.read_text().splitlines() if log.exists() else []
    if not args.report_only:
        cmd = "python benchmarks/trpo_ablation.py " + shlex.join(sys.argv[1:] if argv is None else argv)
        commands = [c for c in commands if c != cmd] + [cmd]
        log.parent.mkdir(parents=True, exist_ok=True)
        log.write_text("\n".join(commands) + "\n")
    text = report(out, args.task, commands)
    (out.parent / f"trpo_ablation_{args.task}.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
