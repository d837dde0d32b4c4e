"""Two MuJoCo releases side by side: the bare physics and our collection on HalfCheetah-v5 and Ant-v5 under two
Python environments that differ in their ``mujoco`` version, in paired, alternating rounds.

    python benchmarks/mujoco_versions.py --python-b /path/to/other/venv/bin/python --rounds 5 --steps 20000

Each round runs, for each environment in turn (A, then B, the order swapped every round), one subprocess that
measures on one thread:
- physics: ``mj_step(nstep=frame_skip)`` + ``mj_rnePostConstraint`` under random controls
  (``benchmarks/collection.py``'s ``physics``), steps/s;
- ours-1: ``EpisodeBatchCollector`` over one ``MujocoTaskEnv`` with ``--rows`` rows, the direct stepper, a fixed
  random (100, 100) policy (``collection.py``'s ``ours``), steps/s;
- trajectory: a hash of the observations of 1,000 gymnasium ``env.step`` calls from ``reset(seed=0)`` under a
  fixed control sequence (equal hashes: the release steps the same numbers).
Ratios B / A are taken round by round (pairing keeps them meaningful when the machine's speed drifts), then
their median. Writes ``<out>.md`` and ``<out>.json`` (default ``benchmarks/results/mujoco_versions``).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TASKS = {"HalfCheetah-v5": "half_cheetah_sre", "Ant-v5": "ant_sre"}

# what one subprocess measures: argv = env_id, task, steps, rows; prints one JSON line (the checkout and
# benchmarks/ on its PYTHONPATH: environment B need not have the package installed)
_PROBE = r"""
import hashlib, json, sys
import numpy as np, torch
torch.set_num_threads(1)
import gymnasium as gym, mujoco
import collection
from torchrl_fpo.envs import make_env
from torchrl_fpo.models import make_actor
env_id, task, steps, rows = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
env = gym.make(env_id)
obs, _ = env.reset(seed=0)
rng = np.random.default_rng(0)
h = hashlib.sha256()
for _ in range(1000):
    obs, *_ = env.step(rng.uniform(env.action_space.low, env.action_space.high))
    h.update(np.ascontiguousarray(obs, dtype=np.float64).tobytes())
probe, _ = make_env(task, rows, seed=0)
torch.manual_seed(0)
sd = make_actor(probe, hidden=(100, 100), activation="relu").state_dict()
probe.close()
print(json.dumps({"mujoco": mujoco.__version__, "trajectory": h.hexdigest()[:16],
                  "physics": collection.physics(env_id, steps),
                  "ours-1": collection.ours(task, rows, 1, steps, sd, stepper="direct")}))
"""


def run_probe(python: str, probe: str, *args) -> dict:
    """Runs ``probe`` (Python source printing one JSON line last) under ``python`` on one thread, with this checkout
    and ``benchmarks/`` on its path (the other environment need not have the package installed); its JSON."""
    path = os.pathsep.join([str(ROOT), str(ROOT / "benchmarks"), *filter(None, [os.environ.get("PYTHONPATH")])])
    res = subprocess.run(
        [python, "-c", probe, *map(str, args)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": path},
    )
    if res.returncode != 0:
        raise RuntimeError(f"{python} {' '.join(map(str, args))} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def measure(python: str, env_id: str, steps: int, rows: int) -> dict:
    return run_probe(python, _PROBE, env_id, TASKS[env_id], steps, rows)


def render(saved: dict) -> str:
    a, b = saved["versions"]["A"], saved["versions"]["B"]
    lines = [
        f"# MuJoCo {a} against {b}",
        "",
        f"Command: `{saved['command']}`",
        "",
        f"Commit {saved['provenance']['git_commit']}, {saved['provenance']['cpu']}, "
        f"{saved['rounds']} paired rounds of {saved['steps']:,} steps each, one thread, ours-1 with "
        f"{saved['rows']} rows. Steps/s: the median over rounds; B / A: the median of the rounds' ratios "
        "(min–max).",
        "",
        f"| task | measure | A: mujoco {a} | B: mujoco {b} | B / A |",
        "|---|---|---|---|---|",
    ]
    for env_id, runs in saved["tasks"].items():
        for key in ("physics", "ours-1"):
            ra, rb = [r[key] for r in runs["A"]], [r[key] for r in runs["B"]]
            ratios = [y / x for x, y in zip(ra, rb)]
            lines.append(
                f"| {env_id} | {key} | {statistics.median(ra):,.0f} | {statistics.median(rb):,.0f} | "
                f"{statistics.median(ratios):.3f} ({min(ratios):.3f}–{max(ratios):.3f}) |"
            )
    lines += ["", "Same trajectory (1,000 gymnasium steps under fixed controls, observations hashed):", ""]
    for env_id, runs in saved["tasks"].items():
        ha, hb = {r["trajectory"] for r in runs["A"]}, {r["trajectory"] for r in runs["B"]}
        lines.append(
            f"- {env_id}: {'yes' if ha == hb and len(ha) == 1 else 'no'} "
            f"(A {', '.join(sorted(ha))}; B {', '.join(sorted(hb))})"
        )
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--python-a", default=sys.executable, help="environment A's interpreter (default: this one)")
    p.add_argument("--python-b", required=True, help="environment B's interpreter")
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--rows", type=int, default=26)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "mujoco_versions"))
    args = p.parse_args(argv)
    for name in ("rounds", "steps", "rows"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    from torchrl_fpo.runs import provenance

    pythons = {"A": args.python_a, "B": args.python_b}
    saved = {
        "command": "python benchmarks/mujoco_versions.py " + shlex.join(sys.argv[1:] if argv is None else argv),
        "provenance": provenance(ROOT),
        "rounds": args.rounds,
        "steps": args.steps,
        "rows": args.rows,
        "versions": {},
        "tasks": {t: {"A": [], "B": []} for t in args.tasks},
    }
    for k in range(args.rounds):
        for env_id in args.tasks:
            for side in ("A", "B") if k % 2 == 0 else ("B", "A"):
                r = measure(pythons[side], env_id, args.steps, args.rows)
                saved["versions"][side] = r["mujoco"]
                saved["tasks"][env_id][side].append(r)
                print(
                    f"round {k + 1} {env_id} {side} (mujoco {r['mujoco']}): physics {r['physics']:,.0f}/s, "
                    f"ours-1 {r['ours-1']:,.0f}/s",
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
