"""What a checkpoint costs: its size, write and load time, and their share of an iteration.

    python benchmarks/checkpoint.py --tasks cliff_walker half_cheetah_sre --iterations 3 --repeats 5

For each task, an FPO-UCB(S) run (the largest state: the GP's data and
hyperparameters beside everything every method has) is built from the recipe's
config at the config's batch size, one torch thread, and trained for
``--iterations`` iterations, each timed (the median is the reference). Then the
run's checkpoint (every component, through :class:`~torchrl_fpo.runs.RunCheckpointer`)
is written and loaded ``--repeats`` times each (medians), twice: as it is after
those iterations, and grown to the size it has at the config's last iteration
(the metrics rows and the GP's data repeated to that many; the J-rollouts and
networks do not grow). The write time's share of ``k`` iterations is reported for
several ``k`` (the recipe's ``checkpoint_every``), with the smallest ``k`` that
keeps the end-of-run checkpoint at or below 2 % of the run's time.
Writes ``<out>.md`` and ``<out>.json`` (default ``benchmarks/results/checkpoint``).
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import statistics
import sys
import tempfile
import time
from pathlib import Path

from torchrl_fpo.runs import RunCheckpointer, compose_train_config, provenance
from torchrl_fpo.runs.build import build

ROOT = Path(__file__).resolve().parents[1]

EVERY = (1, 2, 5, 10, 20, 50)
BUDGET = 0.02


def _compose(overrides: list[str]):
    return compose_train_config(ROOT / "recipes" / "config", overrides)


def _time_io(checkpointer: RunCheckpointer, repeats: int) -> dict:
    writes, loads = [], []
    for r in range(repeats):
        t = time.perf_counter()
        path = checkpointer.save(r + 1)
        writes.append(time.perf_counter() - t)
        t = time.perf_counter()
        step = checkpointer.load_latest()
        loads.append(time.perf_counter() - t)
        assert step == r + 1
    return {
        "size_mb": path.stat().st_size / 2**20,
        "write_s": statistics.median(writes),
        "load_s": statistics.median(loads),
    }


def measure(task: str, iterations: int, repeats: int) -> dict:
    cfg = _compose([f"env={task}", "method=fpo_ucb_s", "threads=1", "progress=false"])
    built = build(cfg)
    trainer = built.trainer
    try:
        trainer.start()
        times = []
        for _ in range(iterations):
            t = time.perf_counter()
            trainer.step()
            times.append(time.perf_counter() - t)
        iteration_s = statistics.median(times)
        with tempfile.TemporaryDirectory() as tmp:
            now = _time_io(RunCheckpointer(Path(tmp) / "now", trainer.checkpoint_components()), repeats)
            # grown to the last iteration's size: N metrics rows, N GP points (the rest does not grow)
            N = int(cfg.iterations)
            history, schedule = trainer.history, trainer.schedule
            trainer.history = [dict(history[i % len(history)], iteration=i + 1) for i in range(N)]
            schedule.X = [schedule.X[i % len(schedule.X)] for i in range(N)]
            schedule.Y = [schedule.Y[i % len(schedule.Y)] for i in range(N)]
            trainer.context.iteration = N
            end = _time_io(RunCheckpointer(Path(tmp) / "at_N", trainer.checkpoint_components()), repeats)
    finally:
        trainer.shutdown()
    share = {k: end["write_s"] / (k * iteration_s) for k in EVERY}
    ok = [k for k in EVERY if share[k] <= BUDGET]
    return {
        "task": task,
        "batch_size": int(cfg.batch_size),
        "iterations_run": iterations,
        "iteration_s": iteration_s,
        "N": int(cfg.iterations),
        "after_iterations": now,
        "at_N": end,
        "write_share_at_N": share,
        "smallest_every_within_budget": ok[0] if ok else None,
    }


def to_markdown(results: list[dict], command: str, prov: dict) -> str:
    lines = [
        "# Checkpoint cost",
        "",
        f"Command: `{command}`",
        "",
        f"Commit {prov['git_commit']} (uncommitted changes: {prov['git_dirty']}), torch "
        f"{prov['versions']['torch']}, torchrl {prov['versions']['torchrl']}, Python {prov['python']}, "
        f"{prov['cpu_count']} CPUs ({prov['cpu']}), one torch thread.",
        "",
        "FPO-UCB(S) at each config's batch size. *After k it.*: the checkpoint after the iterations run here; "
        "*at N*: grown to the config's last iteration (N metrics rows and GP points). Medians over the repeats.",
        "",
        "| task | batch | iteration (s) | size after k it. (MB) | write (s) | load (s) | size at N (MB) | "
        "write at N (s) | load at N (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        a, e = r["after_iterations"], r["at_N"]
        lines.append(
            f"| {r['task']} | {r['batch_size']} | {r['iteration_s']:.2f} | {a['size_mb']:.2f} | "
            f"{a['write_s']:.3f} | {a['load_s']:.3f} | {e['size_mb']:.2f} (N = {r['N']}) | "
            f"{e['write_s']:.3f} | {e['load_s']:.3f} |"
        )
    lines += [
        "",
        "Share of the run's time spent writing the end-of-run checkpoint, by `checkpoint_every` (k):",
        "",
        "| task | " + " | ".join(f"k = {k}" for k in EVERY) + " | smallest k within 2 % |",
        "|---|" + "---|" * (len(EVERY) + 1),
    ]
    for r in results:
        cells = " | ".join(f"{100 * r['write_share_at_N'][k]:.2f} %" for k in EVERY)
        lines.append(f"| {r['task']} | {cells} | {r['smallest_every_within_budget']} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["cliff_walker", "half_cheetah_sre"])
    p.add_argument("--iterations", type=int, default=3, help="iterations timed per task (>= 1)")
    p.add_argument("--repeats", type=int, default=5, help="writes and loads timed (>= 1)")
    p.add_argument(
        "--out",
        default=str(ROOT / "benchmarks" / "results" / "checkpoint"),
        help="output prefix (writes <out>.md and <out>.json)",
    )
    args = p.parse_args(argv)
    if args.iterations < 1:
        p.error(f"--iterations must be >= 1, got {args.iterations}")
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    results = []
    for task in args.tasks:
        r = measure(task, args.iterations, args.repeats)
        print(json.dumps(r), flush=True)
        results.append(r)
    command = shlex.join(["python", "benchmarks/checkpoint.py", *(argv if argv is not None else sys.argv[1:])])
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
