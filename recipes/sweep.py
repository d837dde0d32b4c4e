"""Run a grid of training runs (methods × seeds) and report the quartile table and plots.

    python recipes/sweep.py --env cliff_walker --methods naive random --seeds 0 1 2 \
        --iterations 200 --jobs 2 --out benchmarks/results/cliff_walker_naive_random

Each run is `recipes/train.py` in its own process (one torch thread each, `--jobs`
at a time) writing to `<out>/runs/<method>/seed<k>`. Before anything runs, every
run folder is checked: a finished run with the same settings is skipped, an
unfinished one resumes from its latest checkpoint, and a folder trained with other
settings stops the sweep with the differing keys named. Each run holds its
folder's lock (a second sweep on the same runs fails on them) and ends when the
sweep process dies (on Linux), however it dies. At the end `<out>` holds
`table.md`, `results.json`, `learning_curves.png` and `command.txt`; the table covers every run in `<out>/runs`
(so sweeps of further methods into the same folder extend it), `command.txt`
lists each sweep command that contributed.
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "recipes"))

import yaml  # noqa: E402

from torchrl_fpo.checkpoint import config_differences, upgrade_config  # noqa: E402
from torchrl_fpo.envs import make_base_env  # noqa: E402
from torchrl_fpo.variables import BetaVariable  # noqa: E402
from train import RESUME_NEUTRAL_KEYS, import_task_modules  # noqa: E402  (recipes/train.py; also registers its config resolver)

from torchrl_fpo.reporting import (  # noqa: E402
    experiment_readme, format_markdown, load_runs, per_theta_markdown, plot_learning_curves, plot_psi_mean,
    plot_velocity_histograms, results_table, unfinished_runs,
)

PAPER_CLIFF = {  # the paper's Table 2: Q1 / median / Q3 over 10 seeds
    "fpo_ucb_s": "427.1 / 441.5 / 450.0", "fpo_ucb_a": "335.2 / 432.6 / 440.4",
    "fpo_fitbo_s": "428.1 / 443.6 / 453.1", "fpo_fitbo_a": "372.2 / 438.2 / 451.5",
    "naive": "−1478.7 / −135.5 / 243", "epopt": "−44.4 / 282.1 / 354.4", "random": "345.8 / 358.9 / 373.4",
    "aloq": "33.5 / 57.2 / 77.2",
}
# The MuJoCo columns used the paper's own reward constants, which it does not give: only the ordering compares.
PAPER_CHEETAH = {
    "fpo_ucb_s": "3913.7 / 5464.0 / 5905.5", "fpo_ucb_a": "4435.6 / 5231.8 / 5897.6",
    "fpo_fitbo_s": "2973.9 / 3187.2 / 3923.7", "fpo_fitbo_a": "3686.2 / 4091.1 / 7247.3",
    "naive": "1059.9 / 1071.1 / 1086.0", "epopt": "803.6 / 4066.0 / 4421.0", "random": "1722.3 / 2132.6 / 2645.5",
    "enum": "2442.8 / 2796.0 / 3428.4", "offer": "1093.9 / 1097.4 / 1111.2",
}
PAPER_ANT = {
    "fpo_ucb_s": "490.6 / 674.2 / 713.3", "fpo_ucb_a": "408.1 / 519.4 / 629.7",
    "fpo_fitbo_s": "626.8 / 704.2 / 770.0", "fpo_fitbo_a": "455.7 / 533.1 / 707.0",
    "naive": "−1746.9 / −1669.4 / −1585.2", "epopt": "−1732.3 / −1606.6 / −1454.5", "random": "460.3 / 575.6 / 640.4",
    "enum": "255.7 / 273.4 / 285.6",
}
PAPER = {"cliff_walker": PAPER_CLIFF, "half_cheetah_sre": PAPER_CHEETAH, "ant_sre": PAPER_ANT}


PSI_SMOOTH = 10  # iterations averaged per point of the ψ plot
# The velocity histograms of the final policies (the paper's appendix): at the common θ (no early end),
# with the velocities that matter marked (HalfCheetah: the rare target 4 ± 0.5; Ant: the fragile threshold 2).
VELOCITY_MARKS = {"half_cheetah_sre": (2.0, (3.5, 4.0, 4.5)), "ant_sre": (0.0, (2.0,))}


def _plot_psi(env: str, runs: list[dict], path: Path) -> None:
    """The mean of q_ψ per iteration (the paper's Fig. 2c / 3c / 4c) against the mean of p(θ)."""
    import_task_modules(runs[0]["config"].get("imports") if runs else None)  # a task registered by the runs' modules
    options = {k: v for k, v in (runs[0]["config"]["env"]["options"] if runs else {}).items()
               if k not in ("num_workers", "num_threads", "num_processes")}
    _, variable = make_base_env(env, 1, **options)
    names = variable.psi_names
    if variable.theta_dim != 1 or not (variable.is_discrete or isinstance(variable, BetaVariable)):
        return  # the plot shows one number per ψ: q(rare value) or the Beta's mean
    if variable.is_discrete:
        if len(names) != 1:
            return
        mean = lambda row: row[names[0]]  # noqa: E731  (q(rare value))
        prior, label = float(variable.true_psi[0]), f"q_ψ({names[0][5:]})"
    else:
        mean = lambda row: row[names[0]] / (row[names[0]] + row[names[1]])  # noqa: E731  (Beta mean)
        prior, label = float(variable.prior.mean), "mean of q_ψ (Beta(ψ₁, ψ₂))"
    plot_psi_mean(runs, path, mean, prior, title=f"{env}: ψ schedule\n{PSI_SMOOTH}-iteration moving average, "
                  "median and quartiles over seeds", label=label, smooth=PSI_SMOOTH)


def _composed_config(overrides: list[str]) -> dict:
    """The resolved config train.py would run with these overrides (Hydra's compose API)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        return OmegaConf.to_container(compose("train", overrides=overrides), resolve=True)


def _check_folder(run_dir: Path, overrides: list[str]) -> str:
    """``"finished"``, ``"resume"`` or ``"new"`` for a run folder; raises if it holds a run with another config."""
    saved_path = run_dir / "config.yaml"
    if not saved_path.exists():
        return "new"
    saved = upgrade_config(yaml.safe_load(saved_path.read_text()))
    new = _composed_config(overrides)
    diffs = config_differences(saved, new, RESUME_NEUTRAL_KEYS)
    if diffs:
        raise ValueError(f"{run_dir} holds a run trained with other settings (differing: {', '.join(diffs[:10])}); "
                         "sweep into another --out, or delete that run folder")
    summary = run_dir / "summary.json"
    if summary.exists() and json.loads(summary.read_text()).get("iterations") == new["iterations"]:
        return "finished"
    return "resume"  # unfinished, or extended to more iterations


def _tail(path: Path, lines: int = 15) -> str:
    text = path.read_text(errors="replace").splitlines() if path.exists() else []
    return "\n".join("    " + line for line in text[-lines:])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="cliff_walker")
    p.add_argument("--methods", nargs="+", default=[])
    p.add_argument("--report-only", action="store_true", help="rebuild the table and plots from the runs present")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--iterations", type=int, default=None, help="default: the env config's")
    p.add_argument("--batch-size", type=int, default=None, help="default: the env config's")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", required=True)
    p.add_argument("--extra", nargs="*", default=[], help="more Hydra overrides for every run")
    p.add_argument("--title", default=None, help="the heading of the folder's generated README.md (an about.md "
                   "in --out, if any, is included under it)")
    args = p.parse_args(argv)
    config_dir = ROOT / "recipes" / "config"
    envs = sorted(f.stem for f in (config_dir / "env").glob("*.yaml"))
    methods = sorted(f.stem for f in (config_dir / "method").glob("*.yaml"))
    if args.env not in envs:
        p.error(f"--env must be one of {envs}, got {args.env!r}")
    unknown = [m for m in args.methods if m not in methods]
    if unknown:
        p.error(f"--methods must be among {methods}, got {unknown}")
    if not args.methods and not args.report_only:
        p.error("--methods needs at least one method (or pass --report-only to rebuild the report)")
    if args.jobs < 1:
        p.error(f"--jobs must be >= 1 (runs at a time), got {args.jobs}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def overrides_of(method, seed):
        run_dir = out / "runs" / method / f"seed{seed}"
        ov = [f"env={args.env}", f"method={method}", f"seed={seed}", f"output_dir={run_dir}", "progress=false",
              "threads=1", *args.extra]
        if args.iterations is not None:
            ov.append(f"iterations={args.iterations}")
        if args.batch_size is not None:
            ov.append(f"batch_size={args.batch_size}")
        return run_dir, ov

    def one(method, seed, state):
        run_dir, overrides = overrides_of(method, seed)
        if state == "finished":
            return f"skip {run_dir} (finished)"
        cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), *overrides]
        run_dir.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        env = {**os.environ, "TORCHRL_FPO_PARENT_PID": str(os.getpid())}  # the run ends if the sweep dies
        with open(run_dir / "stdout.txt", "a") as log:  # a resumed run appends to its log
            rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=env)
        if rc != 0:
            raise RuntimeError(f"run failed (exit code {rc}): {shlex.join(cmd)}\nlast lines of "
                               f"{run_dir / 'stdout.txt'}:\n{_tail(run_dir / 'stdout.txt')}")
        return f"{'resumed' if state == 'resume' else 'done'} {run_dir} in {time.perf_counter() - t:.0f} s"

    start = time.perf_counter()
    grid = [] if args.report_only else [(m, s) for s in args.seeds for m in args.methods]
    # every folder checked before anything runs: a folder trained with other settings stops the sweep
    jobs = [(m, s, _check_folder(overrides_of(m, s)[0], overrides_of(m, s)[1])) for m, s in grid]
    with ThreadPoolExecutor(args.jobs) as pool:
        for msg in pool.map(lambda job: one(*job), jobs):
            print(msg, flush=True)
    sweep_wall = time.perf_counter() - start

    runs = [r for r in load_runs(out / "runs") if r["env"] == args.env]  # every method run into this folder
    table = results_table(runs)
    md = format_markdown(table, PAPER.get(args.env))
    per_theta = per_theta_markdown(runs)  # discrete θ: the final return, episode length, velocity per θ value
    if per_theta:
        md += "\n\nMedian over seeds of the final policy's per-θ diagnostics:\n\n" + per_theta
    (out / "table.md").write_text(md + "\n")
    if args.report_only:  # keep the wall time of the last sweep that ran
        prev = out / "results.json"
        sweep_wall = json.loads(prev.read_text()).get("sweep_wall_s") if prev.exists() else None
    (out / "results.json").write_text(json.dumps({"table": table, "sweep_wall_s": sweep_wall,
                                                  "runs": [{k: v for k, v in r.items() if k not in ("metrics", "config")}
                                                           for r in runs]}, indent=2))
    plot_learning_curves(runs, out / "learning_curves.png", title=f"{args.env}: median and quartiles over seeds")
    _plot_psi(args.env, runs, out / "psi_mean.png")
    if args.env in VELOCITY_MARKS and runs and all((Path(r["path"]) / "final_policy.pt").exists() for r in runs):
        theta, marks = VELOCITY_MARKS[args.env]
        plot_velocity_histograms(runs, out / "velocities.png", theta, marks=marks,
                                 title=f"{args.env}: forward velocity of the final policies")
    if not args.report_only:
        cmd = shlex.join(["python", "recipes/sweep.py", *(argv if argv is not None else sys.argv[1:])])
        prev = (out / "command.txt").read_text().splitlines() if (out / "command.txt").exists() else []
        (out / "command.txt").write_text("\n".join([*[c for c in prev if c != cmd], cmd]) + "\n")
    commands = (out / "command.txt").read_text().splitlines() if (out / "command.txt").exists() else []
    title = args.title or f"{args.env}: " + ", ".join(sorted({r["method"] for r in runs}))
    (out / "README.md").write_text(experiment_readme(
        title, runs, md, commands, unfinished_runs(out / "runs"),
        images=[p for p in ("learning_curves.png", "psi_mean.png", "velocities.png") if (out / p).exists()],
        about=(out / "about.md").read_text() if (out / "about.md").exists() else ""))
    print(md)
    if not args.report_only:
        print(f"sweep wall time {sweep_wall:.0f} s with {args.jobs} jobs")


if __name__ == "__main__":
    main()
