"""Two torchrl / tensordict releases side by side: a collection and whole TRPO iterations on HalfCheetah SRE under
two Python environments that differ in those packages, in paired, alternating rounds.

    python benchmarks/torchrl_versions.py --python-b /path/to/other/venv/bin/python --rounds 5

Each round runs, for each environment in turn (A, then B, the order swapped every round), one subprocess that
measures on one thread, with this checkout's code:
- collection: ``EpisodeBatchCollector`` (over TorchRL's ``Collector``) on one ``MujocoTaskEnv`` with ``--rows``
  rows and a fixed random (100, 100) policy (``benchmarks/collection.py``'s ``ours``), steps/s;
- iteration: a Naive run built from the recipe's config at the task's batch (12,500 steps: collection, the TRPO
  update and the J estimate), the median seconds of ``--iterations`` iterations after one untimed;
- the run's parameters after those iterations, hashed (equal hashes: both releases compute the same numbers).
Ratios B / A are taken round by round, then their median. Writes ``<out>.md`` and ``<out>.json`` (default
``benchmarks/results/torchrl_versions``).
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import sys
from pathlib import Path

from mujoco_versions import run_probe

ROOT = Path(__file__).resolve().parents[1]

# what one subprocess measures: argv = steps, rows, iterations; prints one JSON line (the checkout and benchmarks/
# on its PYTHONPATH, so both environments run this code)
_PROBE = r"""
import hashlib, json, statistics, sys, time
from pathlib import Path
import torch
torch.set_num_threads(1)
import mujoco, tensordict, torchrl
import collection
from torchrl_fpo.envs import make_env
from torchrl_fpo.models import make_actor
from torchrl_fpo.runs import compose_train_config
from torchrl_fpo.runs.build import build
steps, rows, iterations = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
probe, _ = make_env("half_cheetah_sre", rows, seed=0)
torch.manual_seed(0)
sd = make_actor(probe, hidden=(100, 100), activation="relu").state_dict()
probe.close()
collect = collection.ours("half_cheetah_sre", rows, 1, steps, sd, stepper="direct")
cfg = compose_train_config(Path("recipes/config").resolve(),
                           ["env=half_cheetah_sre", "method=naive", "threads=1", "progress=false"])
trainer = build(cfg).trainer
trainer.start()
times = []
for k in range(iterations + 1):
    t = time.perf_counter()
    trainer.step()
    if k:
        times.append(time.perf_counter() - t)
h = hashlib.sha256()
for p in trainer.loss.parameters():
    h.update(p.detach().double().numpy().tobytes())
trainer.shutdown()
print(json.dumps({"torchrl": torchrl.__version__, "tensordict": tensordict.__version__, "mujoco": mujoco.__version__,
                  "collection": collect, "iteration_s": statistics.median(times), "params": h.hexdigest()[:16]}))
"""


def measure(python: str, steps: int, rows: int, iterations: int) -> dict:
    return run_probe(python, _PROBE, steps, rows, iterations)


def render(saved: dict) -> str:
    a, b = saved["versions"]["A"], saved["versions"]["B"]
    name = lambda v: f"torchrl {v['torchrl']} / tensordict {v['tensordict']}"  # noqa: E731
    lines = [
        f"# {name(a)} against {name(b)}",
        "",
        f"Command: `{saved['command']}`",
        "",
        f"Commit {saved['provenance']['git_commit']}, {saved['provenance']['cpu']}, mujoco {a['mujoco']} (A) and "
        f"{b['mujoco']} (B), {saved['rounds']} paired rounds, one thread. *Collection*: {saved['steps']:,} steps of "
        f"`EpisodeBatchCollector` with {saved['rows']} rows, steps/s; *iteration*: a HalfCheetah SRE Naive run "
        f"at the task's batch (collection, TRPO update, J estimate), the median of {saved['iterations']} "
        "iterations, seconds. The median over rounds; B / A: the median of the rounds' ratios (min–max), above 1 "
        "for collection and below 1 for an iteration meaning B is faster.",
        "",
        "| measure | A | B | B / A |",
        "|---|---|---|---|",
    ]
    for key, fmt in (("collection", "{:,.0f}"), ("iteration_s", "{:.3f}")):
        ra, rb = [r[key] for r in saved["runs"]["A"]], [r[key] for r in saved["runs"]["B"]]
        ratios = [y / x for x, y in zip(ra, rb)]
        lines.append(
            f"| {key} | {fmt.format(statistics.median(ra))} | {fmt.format(statistics.median(rb))} | "
            f"{statistics.median(ratios):.3f} ({min(ratios):.3f}–{max(ratios):.3f}) |"
        )
    ha, hb = ({r["params"] for r in saved["runs"][s]} for s in ("A", "B"))
    lines += [
        "",
        f"Same parameters after the iterations: {'yes' if ha == hb and len(ha) == 1 else 'no'} "
        f"(A {', '.join(sorted(ha))}; B {', '.join(sorted(hb))}).",
    ]
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--python-a", default=sys.executable, help="environment A's interpreter (default: this one)")
    p.add_argument("--python-b", required=True, help="environment B's interpreter")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--rows", type=int, default=25)
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "torchrl_versions"))
    args = p.parse_args(argv)
    for name in ("rounds", "steps", "rows", "iterations"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    from torchrl_fpo.runs import provenance

    pythons = {"A": args.python_a, "B": args.python_b}
    saved = {
        "command": "python benchmarks/torchrl_versions.py " + shlex.join(sys.argv[1:] if argv is None else argv),
        "provenance": provenance(ROOT),
        "rounds": args.rounds,
        "steps": args.steps,
        "rows": args.rows,
        "iterations": args.iterations,
        "versions": {},
        "runs": {"A": [], "B": []},
    }
    for k in range(args.rounds):
        for side in ("A", "B") if k % 2 == 0 else ("B", "A"):
            r = measure(pythons[side], args.steps, args.rows, args.iterations)
            saved["versions"][side] = {key: r[key] for key in ("torchrl", "tensordict", "mujoco")}
            saved["runs"][side].append(r)
            print(
                f"round {k + 1} {side} (torchrl {r['torchrl']}): collection {r['collection']:,.0f}/s, "
                f"iteration {r['iteration_s']:.3f} s",
                flush=True,
            )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(saved, indent=1))
    text = render(saved)
    out.with_suffix(".md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
