"""What per-row model fields cost the batched MuJoCo env: θ written into each row's model at its reset.

    python benchmarks/model_fields.py --rows 10 --episodes 4 --rounds 5

For each task (HalfCheetah-v5 on the direct stepper, Hopper-v5 on gymnasium's
``step``), the same batched env is built twice: with the task's own reward and no
θ (``StandardTask``) and with a
two-part θ = (torso mass factor ∈ {1, 2}, foot friction factor ~ Beta(2, 2))
written into each row's model at every reset (``ModelFieldTask``, ``scale=True``:
two fields and ``mj_setConst`` per reset). Each round runs ``--episodes``
episodes of every row (resets included) with random actions and no policy, so
the env's own time is what is measured; the two envs alternate within each
round, and the figures are medians over ``--rounds`` rounds. The load average
at the start and end is recorded: on a busy machine the ratio, measured side by
side, is the figure to read. Writes ``<out>.md`` and ``<out>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_fpo.envs.mujoco import MujocoTaskEnv
from torchrl_fpo.envs.tasks import ModelFieldTask, StandardTask
from torchrl_fpo.runs import provenance
from torchrl_fpo.variables import BetaVariable, DiscreteVariable, ProductVariable

ROOT = Path(__file__).resolve().parents[1]

TASKS = {"HalfCheetah-v5": ("ffoot", "direct"), "Hopper-v5": ("foot_geom", "gymnasium")}


def make(env_id: str, fields: bool, rows: int, horizon: int) -> MujocoTaskEnv:
    foot, stepper = TASKS[env_id]
    if fields:
        theta = ProductVariable(
            [DiscreteVariable([1.0, 2.0], [0.9, 0.1]), BetaVariable((2.0, 2.0))], names=["mass", "friction"]
        )
        task = ModelFieldTask(env_id, theta, ("body_mass:torso", f"geom_friction:{foot}:0"), scale=True)
    else:  # the task's own reward, θ a constant that writes nothing
        task = StandardTask(env_id)
    return MujocoTaskEnv(task, rows, horizon=horizon, seed=0, stepper=stepper)


def episodes(env: MujocoTaskEnv, n: int, horizon: int, seed: int) -> tuple[int, float]:
    """``n`` episodes of every row (each reset draws θ from p(θ)); ``(simulated row-steps, seconds)``."""
    g = torch.Generator().manual_seed(seed)
    rows, act = env.batch_size[0], env.action_spec.shape[-1]
    var = env.variable
    start, t0 = env.simulated_steps, time.perf_counter()
    for e in range(n):
        theta = var.sample(var.true_psi, (rows,), generator=g).reshape(rows, var.theta_dim)
        td = env.reset(TensorDict({"theta": theta}, [rows]))
        for _ in range(horizon):
            td = env.step(td.set("action", torch.rand(rows, act, generator=g) * 2 - 1))
            if td["next", "done"].all():
                break
            td = env._step_mdp(td)
    return env.simulated_steps - start, time.perf_counter() - t0


def measure(env_id: str, rows: int, n: int, horizon: int, rounds: int) -> dict:
    envs = {"plain": make(env_id, False, rows, horizon), "fields": make(env_id, True, rows, horizon)}
    rates = {k: [] for k in envs}
    try:
        episodes(envs["plain"], 1, 20, 99), episodes(envs["fields"], 1, 20, 99)  # warm-up
        for r in range(rounds):
            order = list(envs) if r % 2 == 0 else list(envs)[::-1]
            for k in order:
                steps, secs = episodes(envs[k], n, horizon, r)
                rates[k].append(steps / secs)
    finally:
        for env in envs.values():
            env.close()
    plain, fields = statistics.median(rates["plain"]), statistics.median(rates["fields"])
    ratios = [f / p for f, p in zip(rates["fields"], rates["plain"])]
    return {
        "env_id": env_id,
        "stepper": TASKS[env_id][1],
        "rows": rows,
        "episodes": n,
        "horizon": horizon,
        "plain_steps_per_s": plain,
        "fields_steps_per_s": fields,
        "ratio": statistics.median(ratios),
        "ratio_min": min(ratios),
        "ratio_max": max(ratios),
        "rounds": rounds,
    }


def to_markdown(results: list[dict], command: str, prov: dict, load: tuple[float, float]) -> str:
    lines = [
        "# Per-row model fields in the batched MuJoCo env",
        "",
        f"Command: `{command}`  ",
        f"Commit {prov.get('git_commit', '?')}"
        f"{' (dirty tree)' if prov.get('git_dirty') else ''}; torch {prov['versions'].get('torch')}, "
        f"mujoco {prov['versions'].get('mujoco')}, gymnasium {prov['versions'].get('gymnasium')}; "
        f"{prov.get('cpu_count')} CPUs ({prov.get('cpu')}); "
        f"load average {load[0]:.1f} at the start, {load[1]:.1f} at the end.",
        "",
        "Simulated row-steps per second with random actions, no policy (resets included; every episode of every row),",
        "median over the rounds; the ratio is fields / plain within each round (median, and its range).",
        "",
        "| task | stepper | rows | plain (steps/s) | θ → 2 model fields per reset (steps/s) | ratio | range |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['env_id']} | {r['stepper']} | {r['rows']} | {r['plain_steps_per_s']:,.0f} | "
            f"{r['fields_steps_per_s']:,.0f} | {r['ratio']:.3f} | {r['ratio_min']:.3f}–{r['ratio_max']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    p.add_argument("--rows", type=int, default=10)
    p.add_argument("--episodes", type=int, default=4, help="episodes of every row per round")
    p.add_argument("--horizon", type=int, default=500)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument(
        "--out",
        default=str(ROOT / "benchmarks" / "results" / "model_fields"),
        help="output prefix (writes <out>.md and <out>.json)",
    )
    args = p.parse_args(argv)
    for name in ("rows", "episodes", "horizon", "rounds"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    torch.set_num_threads(1)
    load0 = os.getloadavg()[0]
    results = []
    for env_id in args.tasks:
        r = measure(env_id, args.rows, args.episodes, args.horizon, args.rounds)
        print(json.dumps(r), flush=True)
        results.append(r)
    load = (load0, os.getloadavg()[0])
    command = shlex.join(["python", "benchmarks/model_fields.py", *(argv if argv is not None else sys.argv[1:])])
    prov = provenance(ROOT)
    md = to_markdown(results, command, prov, load)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(md)
    out.with_suffix(".json").write_text(
        json.dumps(
            {
                "command": command,
                "provenance": prov,
                "load_average": load,
                "platform": platform.platform(),
                "results": results,
            },
            indent=2,
        )
    )
    print(md)
    return results


if __name__ == "__main__":
    main()
