"""Collection throughput on HalfCheetah-v5 and Ant-v5, all in one run, the (100, 100) policy in the loop.

    python benchmarks/collection.py --steps 10000

Rows, each timed over at least `--steps` env steps (random initial policy):
- raw: one gymnasium env, `env.step` in a Python loop, the policy's torch MLP
  called on each single observation (the reference: what a hand-written loop gets);
- torchrl: TorchRL's `Collector` over one `GymEnv` with the same policy as a
  `ProbabilisticActor`;
- ours-1: `EpisodeBatchCollector` over one `MujocoSREEnv` with `--rows` rows
  (whole-episode batches, θ sampled per row);
- ours-2: the same rows split over a `ParallelEnv` of 2 workers.
Steps/s and ratios to `torchrl` and to `raw`. Writes
benchmarks/results/collection.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torchrl.collectors import Collector
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchrl_fpo.envs import make_env  # noqa: E402
from torchrl_fpo.models import make_actor  # noqa: E402
from torchrl_fpo.trainer import EpisodeBatchCollector  # noqa: E402

TASKS = {"HalfCheetah-v5": "half_cheetah_sre", "Ant-v5": "ant_sre"}


def raw(env_id: str, actor, steps: int) -> float:
    env = gym.make(env_id).unwrapped
    net = actor.module[0].net
    obs, _ = env.reset(seed=0)
    low, high = env.action_space.low, env.action_space.high
    t = time.perf_counter()
    with torch.no_grad():
        for i in range(steps):
            loc, scale = net(torch.as_tensor(obs, dtype=torch.float32))
            a = (loc + scale * torch.randn_like(loc)).numpy()
            obs, r, term, trunc, info = env.step(np.clip(a, low, high))
            if term or (i + 1) % 500 == 0:
                obs, _ = env.reset()
    return steps / (time.perf_counter() - t)


def torchrl_collector(env_id: str, actor, steps: int) -> float:
    env = TransformedEnv(GymEnv(env_id), DoubleToFloat())  # gymnasium's MuJoCo observations are float64
    col = Collector(env, actor, frames_per_batch=1000, total_frames=-1, max_frames_per_traj=500,
                    auto_register_policy_transforms=False)
    it = iter(col)
    next(it)  # warm-up
    n, t = 0, time.perf_counter()
    while n < steps:
        n += next(it).numel()
    rate = n / (time.perf_counter() - t)
    col.shutdown()
    return rate


def ours(task: str, rows: int, workers: int, steps: int, actor_sd) -> float:
    env, _ = make_env(task, rows, seed=0, num_workers=workers)
    actor = make_actor(env, hidden=(100, 100), activation="relu")
    actor.load_state_dict(actor_sd)
    col = EpisodeBatchCollector(env, actor, batch_size=rows * 500, horizon=500)
    col.collect()  # warm-up (and worker start-up)
    n, t = 0, time.perf_counter()
    while n < steps:
        n += col.collect().shape[0]
    rate = n / (time.perf_counter() - t)
    col.shutdown()  # also closes the env (and its workers)
    return rate


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=list(TASKS))
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--rows", type=int, default=26)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    results = []
    for env_id in args.envs:
        torch.manual_seed(0)
        probe, _ = make_env(TASKS[env_id], 1, seed=0)
        actor = make_actor(probe, hidden=(100, 100), activation="relu")
        r = {"env": env_id, "raw": raw(env_id, actor, args.steps),
             "torchrl": torchrl_collector(env_id, actor, args.steps),
             "ours-1": ours(TASKS[env_id], args.rows, 1, args.steps, actor.state_dict()),
             "ours-2": ours(TASKS[env_id], args.rows, 2, args.steps, actor.state_dict())}
        results.append(r)
        print(r, flush=True)
    lines = ["| env | raw gymnasium (steps/s) | TorchRL Collector, one GymEnv | ours, 1 worker | ours, 2 workers | "
             "ours-2 / TorchRL | ours-2 / raw | ours-1 / raw |", "|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r['env']} | {r['raw']:.0f} | {r['torchrl']:.0f} | {r['ours-1']:.0f} | {r['ours-2']:.0f} | "
                     f"{r['ours-2'] / r['torchrl']:.2f} | {r['ours-2'] / r['raw']:.2f} | {r['ours-1'] / r['raw']:.2f} |")
    cmd = shlex.join(["python", "benchmarks/collection.py", *(argv if argv is not None else sys.argv[1:])])
    note = f"\n{args.rows} rows for ours; at least {args.steps} steps per row of the table. Command: `{cmd}`\n"
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "collection.md").write_text("\n".join(lines) + "\n" + note)
    (out / "collection.json").write_text(json.dumps({"results": results, "command": cmd}, indent=2))
    print("\n".join(lines) + note)


if __name__ == "__main__":
    main()
