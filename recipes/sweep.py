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

import yaml
from omegaconf import OmegaConf

from torchrl_fpo.envs.registry import import_task_modules
from torchrl_fpo.reporting import write_report
from torchrl_fpo.runs import compose_train_config, config_differences, upgrade_config
from torchrl_fpo.runs.lifecycle import RESUME_NEUTRAL_KEYS

ROOT = Path(__file__).resolve().parents[1]


def _composed_config(overrides: list[str]) -> dict:
    """The resolved config train.py would run with these overrides (Hydra's compose API)."""
    return OmegaConf.to_container(compose_train_config(ROOT / "recipes" / "config", overrides), resolve=True)


def _check_folder(run_dir: Path, overrides: list[str]) -> str:
    """``"finished"``, ``"resume"`` or ``"new"`` for a run folder; raises if it holds a run with another config."""
    saved_path = run_dir / "config.yaml"
    if not saved_path.exists():
        return "new"
    saved = upgrade_config(yaml.safe_load(saved_path.read_text()))
    new = _composed_config(overrides)
    diffs = config_differences(saved, new, RESUME_NEUTRAL_KEYS)
    if diffs:
        raise ValueError(
            f"{run_dir} holds a run trained with other settings (differing: {', '.join(diffs[:10])}); "
            "sweep into another --out, or delete that run folder"
        )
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
    p.add_argument(
        "--title",
        default=None,
        help="the heading of the folder's generated README.md (an about.md in --out, if any, is included under it)",
    )
    p.add_argument(
        "--compare-with",
        nargs="+",
        default=None,
        metavar="FOLDER",
        help="other experiment folders whose runs the page sets beside these, seed for seed (written to "
        "--out's compare.txt, relative to --out, so --report-only keeps them)",
    )
    p.add_argument(
        "--include",
        nargs="+",
        default=None,
        metavar="FOLDER:METHOD[,METHOD]",
        help="add those methods' finished runs of another experiment folder to the table and plots, "
        "as rows of their own (written to --out's include.txt, relative to --out, so "
        "--report-only keeps them)",
    )
    p.add_argument(
        "--pool",
        nargs="+",
        default=None,
        metavar="LABEL=METHOD,METHOD[,...]",
        help="add a table row LABEL over the runs of those methods together (say, one setting over "
        "both fingerprints; written to --out's pool.txt, so --report-only keeps them)",
    )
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
    if args.compare_with is not None:
        missing = [f for f in args.compare_with if not Path(f).is_dir()]
        if missing:
            p.error(f"--compare-with must name experiment folders, got {missing} (not folders)")
        (out / "compare.txt").write_text(
            "".join(os.path.relpath(Path(f).resolve(), out.resolve()) + "\n" for f in args.compare_with)
        )
    if args.include is not None:
        lines = []
        for item in args.include:
            folder, _, names = item.rpartition(":")
            if not folder or not names or not (Path(folder) / "runs").is_dir():
                p.error(f"--include takes FOLDER:METHOD[,METHOD] with FOLDER an experiment folder, got {item!r}")
            lines.append(" ".join([os.path.relpath(Path(folder).resolve(), out.resolve()), *names.split(",")]) + "\n")
        (out / "include.txt").write_text("".join(lines))
    if args.pool is not None:
        lines = []
        for item in args.pool:
            label, _, names = item.partition("=")
            members = [m for m in names.split(",") if m]
            if not label or " " in label or len(members) < 2:
                p.error(
                    f"--pool takes LABEL=METHOD,METHOD[,...] (a label without spaces, two methods or more), "
                    f"got {item!r}"
                )
            lines.append(" ".join([label, *members]) + "\n")
        (out / "pool.txt").write_text("".join(lines))

    def overrides_of(method, seed):
        run_dir = out / "runs" / method / f"seed{seed}"
        # the run starts in the checkout (cwd=ROOT): a relative --out is the caller's folder, so it goes absolute
        ov = [
            f"env={args.env}",
            f"method={method}",
            f"seed={seed}",
            f"output_dir={run_dir.resolve()}",
            "progress=false",
            "threads=1",
            *args.extra,
        ]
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
            raise RuntimeError(
                f"run failed (exit code {rc}): {shlex.join(cmd)}\nlast lines of "
                f"{run_dir / 'stdout.txt'}:\n{_tail(run_dir / 'stdout.txt')}"
            )
        final = json.loads((run_dir / "summary.json").read_text()).get("final_J")
        return (
            f"{'resumed' if state == 'resume' else 'done'} {method} seed {seed}: final J "
            f"{final:.1f} in {time.perf_counter() - t:.0f} s ({run_dir})"
        )

    start = time.perf_counter()
    grid = [] if args.report_only else [(m, s) for s in args.seeds for m in args.methods]
    # every folder checked before anything runs: a folder trained with other settings stops the sweep
    jobs = [(m, s, _check_folder(overrides_of(m, s)[0], overrides_of(m, s)[1])) for m, s in grid]
    to_run = sum(state != "finished" for _, _, state in jobs)
    with ThreadPoolExecutor(args.jobs) as pool:
        ran = 0
        for (_, _, state), msg in zip(jobs, pool.map(lambda job: one(*job), jobs)):
            if state != "finished":  # the time left, from the runs so far (in the order they were started)
                ran += 1
                left = (time.perf_counter() - start) / ran * (to_run - ran)
                msg += f"; {ran} of {to_run} runs done, about {left / 60:.0f} min left"
            print(msg, flush=True)
    sweep_wall = time.perf_counter() - start

    if not args.report_only:
        cmd = shlex.join(["python", "recipes/sweep.py", *(argv if argv is not None else sys.argv[1:])])
        prev = (out / "command.txt").read_text().splitlines() if (out / "command.txt").exists() else []
        (out / "command.txt").write_text("\n".join([*[c for c in prev if c != cmd], cmd]) + "\n")
    if args.report_only:  # keep the wall time of the last sweep that ran
        prev = out / "results.json"
        sweep_wall = json.loads(prev.read_text()).get("sweep_wall_s") if prev.exists() else None
    for item in args.extra:  # the report needs the user's tasks too: the modules this command line names
        if item.startswith("imports="):
            import_task_modules(yaml.safe_load(item.partition("=")[2]))
    md = write_report(out, args.env, title=args.title, runs_root=out / "runs", sweep_wall_s=sweep_wall)
    print(md)
    if not args.report_only:
        print(f"sweep wall time {sweep_wall:.0f} s with {args.jobs} jobs")


if __name__ == "__main__":
    main()
