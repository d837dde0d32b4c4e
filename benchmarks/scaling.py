"""How the work spreads over cores: a sweep on 1 and 2 joblib workers, one paper-scale HalfCheetah SRE
collection over Ray actors, and the paper-scale sweep's wall time on a 100-core allocation estimated from
measured per-run costs.

    python benchmarks/scaling.py

1. **Sweep.** ``--sweep-runs`` short cliff walker runs (Naive, ``--sweep-iterations`` iterations at the
   task's batch) as one Hydra multirun of ``recipes/train.py`` through the joblib launcher, once with
   ``hydra.launcher.n_jobs=1`` and once with 2; the wall time of each whole command (Python start-up,
   Hydra, the final evaluations included) and the runs' own ``train_wall_s``.
2. **Collection.** One paper-scale HalfCheetah SRE batch (12,500 steps in whole episodes over 25 rows,
   the (100, 100) policy in the loop) collected by the trainer's ``EpisodeBatchCollector`` with all
   rows in this process, with the rows split over this process and 1 or 2 Ray actors
   (``row_backend="ray"``), and over this process and one forked row process (``row_backend="fork"``)
   for reference; the median over ``--collect-rounds`` batches after a warm-up batch. Ray is started
   here with ``ray.init(num_cpus=2)`` (this host only). Skipped when Ray is not installed.
3. **Paper-scale estimate.** The paper's grid is 3 tasks × their methods × 10 seeds at 1000 iterations
   of 12,500 steps (the cliff walker: 500 × 10,000). A run's cost is estimated as
   ``iterations × t₁₀ × g``: ``t₁₀`` is the mean iteration time of the first 10 iterations of a run at
   the paper's batch, measured here (``recipes/train.py``, one thread, FPO-UCB(S) estimating J after
   every update and Naive after every 10th, as the experiments do), and ``g`` is how much a whole run's
   mean iteration outgrows its first 10 in the committed runs of that task (the BO's growing data,
   longer episodes as the policy learns), the median over those runs' seeds; a committed run shorter
   than the paper's is continued at the mean of its last 50 iterations. The cliff walker's
   committed runs are at the paper's budget, so their median ``train_wall_s`` is used as it is. Every
   FPO variant is costed as FPO-UCB(S) and every other TRPO method as Naive; ALOQ, outside the TRPO
   loop, is left out. The runs are then placed on 100 single-core slots longest first (LPT), which
   gives the allocation's wall time; a run cannot finish sooner than its own cost.

Writes ``<out>.md`` and ``<out>.json``; the command is recorded in both.
"""

from __future__ import annotations

import argparse
import csv
import glob
import heapq
import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchrl_fpo.runs import provenance

ROOT = Path(__file__).resolve().parents[1]

FPO, BASELINE = "fpo", "baseline"
# The paper's grid, by task: every TRPO method the package runs there and its cost class.
GRID = {
    "cliff_walker": {
        "naive": BASELINE,
        "random": BASELINE,
        "epopt": BASELINE,
        "offer": BASELINE,
        "fpo_ucb_s": FPO,
        "fpo_ucb_a": FPO,
        "fpo_fitbo_s": FPO,
        "fpo_fitbo_a": FPO,
    },
    "half_cheetah_sre": {
        "naive": BASELINE,
        "random": BASELINE,
        "enum": BASELINE,
        "epopt": BASELINE,
        "offer": BASELINE,
        "fpo_ucb_s": FPO,
        "fpo_ucb_a": FPO,
        "fpo_fitbo_s": FPO,
        "fpo_fitbo_a": FPO,
    },
    "ant_sre": {
        "naive": BASELINE,
        "random": BASELINE,
        "enum": BASELINE,
        "epopt": BASELINE,
        **{f"fixed_{x}": BASELINE for x in ("0.3", "0.4", "0.5", "0.6", "0.7")},
        "fpo_ucb_s": FPO,
        "fpo_ucb_a": FPO,
        "fpo_fitbo_s": FPO,
        "fpo_fitbo_a": FPO,
    },
}
PAPER = {"cliff_walker": (500, 10000), "half_cheetah_sre": (1000, 12500), "ant_sre": (1000, 12500)}
CLASS_METHOD = {FPO: "fpo_ucb_s", BASELINE: "naive"}
# committed runs that give each task's growth factor (or, for the cliff walker, the whole-run cost)
COMMITTED = {
    "cliff_walker": "experiments/cliff_walker",
    "half_cheetah_sre": "experiments/half_cheetah_sre_1000",
    "ant_sre": "experiments/ant_sre_trpo",
}
CHEAP_FINAL_EVAL = ["final_eval.rollouts_per_node=1", "final_eval.max_nodes=15"]


def _train(args: list[str], timeout: float) -> float:
    """Runs ``recipes/train.py`` with ``args``; its wall time (s)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), HYDRA_FULL_ERROR="1")
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "train.py"), *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"recipes/train.py {' '.join(args)} failed:\n{out.stderr[-3000:]}")
    return wall


def sweep(runs: int, iterations: int, workdir: Path) -> list[dict]:
    results = []
    for jobs in (1, 2):
        folder = workdir / f"sweep_jobs{jobs}"
        wall = _train(
            [
                "-m",
                "env=cliff_walker",
                "method=naive",
                "seed=" + ",".join(map(str, range(runs))),
                f"iterations={iterations}",
                "threads=1",
                "progress=false",
                "checkpoint_every=0",
                *CHEAP_FINAL_EVAL,
                f"hydra.launcher.n_jobs={jobs}",
                f"hydra.sweep.dir={folder}",
            ],
            timeout=3600,
        )
        summaries = [json.loads(Path(p).read_text()) for p in glob.glob(str(folder / "runs/*/*/*/summary.json"))]
        if len(summaries) != runs:
            raise RuntimeError(f"expected {runs} finished runs under {folder}, found {len(summaries)}")
        results.append(
            {
                "jobs": jobs,
                "runs": runs,
                "iterations": iterations,
                "wall_s": wall,
                "run_train_wall_s": statistics.median(s["train_wall_s"] for s in summaries),
            }
        )
        print(json.dumps(results[-1]), flush=True)
    return results


def _collect_once(backend: str, processes: int, rounds: int) -> dict:
    from torchrl_fpo.collectors import EpisodeBatchCollector
    from torchrl_fpo.envs import make_env
    from torchrl_fpo.models import make_actor

    torch.manual_seed(0)
    env, _ = make_env("half_cheetah_sre", 25, seed=0, horizon=500, num_processes=processes, row_backend=backend)
    try:
        actor = make_actor(env, hidden=(100, 100), activation="relu")
        col = EpisodeBatchCollector(env, actor, batch_size=12500, horizon=500)
        col.collect()  # warm-up: actors started, first resets
        times = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            batch = col.collect()
            times.append(time.perf_counter() - t0)
        steps = int(batch.numel())
        col.shutdown()
    finally:
        env.close()
    secs = statistics.median(times)
    return {
        "backend": backend,
        "processes": processes,
        "actors": processes - 1 if backend == "ray" else 0,
        "batch_steps": steps,
        "collect_s": secs,
        "collect_s_min": min(times),
        "collect_s_max": max(times),
        "steps_per_s": steps / secs,
        "rounds": rounds,
    }


def collection(rounds: int) -> list[dict] | None:
    try:
        import ray
    except ImportError:
        print("Ray is not installed (pip install -e '.[ray]'): the collection part is skipped", flush=True)
        return None
    results = [_collect_once("fork", 1, rounds), _collect_once("fork", 2, rounds)]
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        results += [_collect_once("ray", 2, rounds), _collect_once("ray", 3, rounds)]
    finally:
        ray.shutdown()
    base = results[0]["collect_s"]
    for r in results:
        r["speedup"] = base / r["collect_s"]
        print(json.dumps(r), flush=True)
    return results


def _iteration_times(path: Path) -> list[float]:
    """Each iteration's wall time from a run's ``metrics.csv`` (its ``wall_s`` is the time since training began)."""
    with open(path) as f:
        wall = [float(row["wall_s"]) for row in csv.DictReader(f)]
    return [b - a for a, b in zip([0.0, *wall[:-1]], wall)]


def first_iterations(task: str, cls: str, k: int, workdir: Path) -> dict:
    """Mean iteration time of the first ``k`` iterations at the paper's batch, measured now."""
    batch = PAPER[task][1]
    out = workdir / f"t10_{task}_{cls}"
    extra = [] if cls == FPO else ["eval_every=10"]
    _train(
        [
            f"env={task}",
            f"method={CLASS_METHOD[cls]}",
            "seed=0",
            f"iterations={k}",
            f"batch_size={batch}",
            "threads=1",
            "progress=false",
            "checkpoint_every=0",
            *CHEAP_FINAL_EVAL,
            *extra,
            f"output_dir={out}",
        ],
        timeout=3600,
    )
    walls = _iteration_times(out / "metrics.csv")
    return {
        "task": task,
        "class": cls,
        "method": CLASS_METHOD[cls],
        "iterations": k,
        "batch_size": batch,
        "t10_s": statistics.mean(walls),
    }


def _growth(walls: list[float], k: int, iterations: int, tail: int = 50) -> float:
    """A run's mean iteration over its first ``k``; a run shorter than ``iterations`` is continued at the mean of
    its last ``tail`` iterations."""
    longer = max(iterations - len(walls), 0) * statistics.mean(walls[-tail:])
    return (sum(walls) + longer) / (max(iterations, len(walls)) * statistics.mean(walls[:k]))


def committed(task: str, cls: str, k: int) -> dict:
    """From the committed runs of ``task``: the growth factor, or (cliff walker) the whole-run cost."""
    folder = ROOT / COMMITTED[task]
    methods = [m for m, c in GRID[task].items() if c == cls]
    runs = []
    for m in methods:
        for s in sorted(glob.glob(str(folder / "runs" / m / "seed*" / "summary.json"))):
            summary = json.loads(Path(s).read_text())
            walls = _iteration_times(Path(s).parent / "metrics.csv")
            runs.append(
                {
                    "method": m,
                    "seed": summary["seed"],
                    "iterations": summary["iterations"],
                    "batch_size": summary["config"]["batch_size"],
                    "train_wall_s": summary["train_wall_s"],
                    "growth": _growth(walls, k, PAPER[task][0]),
                }
            )
    if not runs:
        raise RuntimeError(f"no committed {cls} runs of {task} under {folder}")
    return {
        "folder": COMMITTED[task],
        "runs": len(runs),
        "methods": sorted({r["method"] for r in runs}),
        "iterations": runs[0]["iterations"],
        "batch_size": runs[0]["batch_size"],
        "growth": statistics.median(r["growth"] for r in runs),
        "train_wall_s": statistics.median(r["train_wall_s"] for r in runs),
    }


def lpt(costs: list[float], slots: int) -> float:
    """Wall time of ``costs`` on ``slots`` single-core slots, longest first, each to the least loaded slot."""
    heap = [0.0] * min(slots, len(costs))
    for c in sorted(costs, reverse=True):
        heapq.heappush(heap, heapq.heappop(heap) + c)
    return max(heap)


def estimate(k: int, seeds: int, cores: int, workdir: Path) -> dict:
    per_run, details = {}, []
    for task in GRID:
        iterations, batch = PAPER[task]
        for cls in (FPO, BASELINE):
            c = committed(task, cls, k)
            if task == "cliff_walker":  # committed at the paper's budget
                if (c["iterations"], c["batch_size"]) != (iterations, batch):
                    raise RuntimeError(f"{c['folder']} is not at the paper's budget {iterations} × {batch}")
                cost, t10 = c["train_wall_s"], None
            else:
                t10 = first_iterations(task, cls, k, workdir)["t10_s"]
                cost = iterations * t10 * c["growth"]
            per_run[task, cls] = cost
            details.append(
                {
                    "task": task,
                    "class": cls,
                    "iterations": iterations,
                    "batch_size": batch,
                    "t10_s": t10,
                    "growth": c["growth"],
                    "growth_from": c,
                    "run_s": cost,
                }
            )
            print(json.dumps(details[-1]), flush=True)
    costs, counts = [], {}
    for task, methods in GRID.items():
        for cls in methods.values():
            costs += [per_run[task, cls]] * seeds
            counts[task] = counts.get(task, 0) + seeds
    total = sum(costs)
    return {
        "seeds": seeds,
        "cores": cores,
        "runs": len(costs),
        "runs_per_task": counts,
        "per_run": details,
        "core_hours": total / 3600,
        "wall_h": lpt(costs, cores) / 3600,
        "lower_bound_h": max(max(costs), total / cores) / 3600,
    }


def _f(x, fmt="{:.2f}"):
    return "—" if x is None else fmt.format(x)


def to_markdown(res: dict, command: str, prov: dict, load: tuple[float, float]) -> str:
    lines = [
        "# Scaling: sweeps over workers, collection over Ray actors, the paper-scale estimate",
        "",
        f"Command: `{command}`  ",
        f"Commit {prov.get('git_commit', '?')}"
        f"{' (dirty tree)' if prov.get('git_dirty') else ''}; torch {prov['versions'].get('torch')}, "
        f"torchrl {prov['versions'].get('torchrl')}, mujoco {prov['versions'].get('mujoco')}"
        f"{', ray ' + res['ray_version'] if res.get('ray_version') else ''}; {prov.get('cpu_count')} CPUs "
        f"({prov.get('cpu')}); load average {load[0]:.1f} at the start, {load[1]:.1f} at the end.",
        "",
    ]
    if res.get("sweep"):
        s1, s2 = res["sweep"]
        lines += [
            "## A sweep on 1 and 2 joblib workers",
            "",
            f"{s1['runs']} cliff walker Naive runs of {s1['iterations']} iterations as one "
            "`recipes/train.py -m` multirun (the whole command's wall time; each run's own training time "
            "is its median `train_wall_s`).",
            "",
            "| workers | sweep wall (s) | a run's training (s) | speed-up |",
            "|---|---|---|---|",
        ]
        for s in (s1, s2):
            lines.append(
                f"| {s['jobs']} | {s['wall_s']:.1f} | {s['run_train_wall_s']:.1f} | {s1['wall_s'] / s['wall_s']:.2f}× |"
            )
        lines += [
            "",
            f"Two workers finish the sweep {s1['wall_s'] / s2['wall_s']:.2f}× as fast as one (ideal 2×); "
            f"each run trains {s2['run_train_wall_s'] / s1['run_train_wall_s']:.2f}× as long with the "
            "other core busy.",
            "",
        ]
    if res.get("collection"):
        lines += [
            "## One paper-scale HalfCheetah SRE collection over Ray actors",
            "",
            "12,500 steps in whole episodes over 25 rows, the (100, 100) policy in the loop, the trainer's "
            "collector; median over the rounds (range in brackets).",
            "",
            "| rows on | collection (s) | steps/s | speed-up |",
            "|---|---|---|---|",
        ]
        for r in res["collection"]:
            where = (
                "this process"
                if r["processes"] == 1
                else f"this process + {r['processes'] - 1} forked"
                if r["backend"] == "fork"
                else f"this process + {r['actors']} Ray actor{'s' if r['actors'] > 1 else ''}"
            )
            lines.append(
                f"| {where} | {r['collect_s']:.2f} ({r['collect_s_min']:.2f}–{r['collect_s_max']:.2f}) | "
                f"{r['steps_per_s']:,.0f} | {r['speedup']:.2f}× |"
            )
        lines.append("")
    e = res["estimate"]
    lines += [
        "## The paper-scale sweep on a 100-core allocation",
        "",
        f"{e['runs']} runs ({', '.join(f'{t}: {n}' for t, n in e['runs_per_task'].items())}; "
        f"{e['seeds']} seeds of every TRPO method of each task). A run's cost: iterations × t₁₀ × g "
        "(t₁₀ measured here, g from the committed runs named), or the committed runs' median when they are "
        "at the paper's budget.",
        "",
        "| task | cost class | budget | t₁₀ (s/iteration) | g | from | estimated run (h) |",
        "|---|---|---|---|---|---|---|",
    ]
    for d in e["per_run"]:
        g = d["growth_from"]
        src = (
            f"{g['folder']} ({g['runs']} runs, {g['iterations']} × {g['batch_size']:,}"
            f"{', whole-run median' if d['t10_s'] is None else ''})"
        )
        lines.append(
            f"| {d['task']} | {d['class']} | {d['iterations']} × {d['batch_size']:,} | {_f(d['t10_s'])} | "
            f"{d['growth']:.2f} | {src} | {d['run_s'] / 3600:.2f} |"
        )
    lines += [
        "",
        f"In all **{e['core_hours']:.0f} core-hours**; on {e['cores']} cores, longest runs first, "
        f"**{e['wall_h']:.1f} h** of wall time (no schedule can beat {e['lower_bound_h']:.1f} h: the longest "
        "run, or the total over the cores). The per-run costs come from a machine whose second core "
        "delivers little, so a cluster core is likely faster; FITBO variants are costed as FPO-UCB(S).",
        "",
    ]
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sweep-runs", type=int, default=4)
    p.add_argument("--sweep-iterations", type=int, default=15)
    p.add_argument("--collect-rounds", type=int, default=5)
    p.add_argument("--first-iterations", type=int, default=10, help="k: iterations timed per (task, class)")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--cores", type=int, default=100)
    p.add_argument("--skip", nargs="*", default=[], choices=["sweep", "collection"], help="parts not run")
    p.add_argument(
        "--out",
        default=str(ROOT / "benchmarks" / "results" / "scaling"),
        help="output prefix (writes <out>.md and <out>.json)",
    )
    args = p.parse_args(argv)
    for name in ("sweep_runs", "sweep_iterations", "collect_rounds", "first_iterations", "seeds", "cores"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    torch.set_num_threads(1)
    load0 = os.getloadavg()[0]
    res = {}
    with tempfile.TemporaryDirectory(prefix="fpo-scaling-") as tmp:
        workdir = Path(tmp)
        if "sweep" not in args.skip:
            res["sweep"] = sweep(args.sweep_runs, args.sweep_iterations, workdir)
        if "collection" not in args.skip:
            res["collection"] = collection(args.collect_rounds)
            if res["collection"] is not None:
                import ray

                res["ray_version"] = ray.__version__
        res["estimate"] = estimate(args.first_iterations, args.seeds, args.cores, workdir)
    load = (load0, os.getloadavg()[0])
    command = shlex.join(["python", "benchmarks/scaling.py", *(argv if argv is not None else sys.argv[1:])])
    prov = provenance(ROOT)
    md = to_markdown(res, command, prov, load)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(md)
    out.with_suffix(".json").write_text(
        json.dumps(
            {"command": command, "provenance": prov, "load_average": load, "platform": platform.platform(), **res},
            indent=2,
        )
    )
    print(md)
    return res


if __name__ == "__main__":
    main()
