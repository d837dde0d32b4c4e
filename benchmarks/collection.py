"""Collection throughput on HalfCheetah-v5 and Ant-v5, all in one run, the (100, 100) policy in the loop.

    python benchmarks/collection.py --steps 10000

Rows, each timed over at least `--steps` env steps (random initial policy):
- physics / physics-2t: the physics of an env step alone (`mj_step` with
  `nstep=frame_skip` and `mj_rnePostConstraint`, random controls, no policy),
  on one thread and on two threads with an env each: the ceiling of any
  collector here, and what the second core adds to bare MuJoCo;
- raw: one gymnasium env, `env.step` in a Python loop, the policy's torch MLP
  called on each single observation (the reference: what a hand-written loop gets);
- torchrl: TorchRL's `Collector` over one `GymEnv` with the same policy as a
  `ProbabilisticActor`;
- physics-batch: the same physics for `--rows` envs in one `mujoco.batch.Batch`
  on one thread (one C++ call per env step; no `mj_rnePostConstraint`, which the
  batch lacks);
- ours-1: `EpisodeBatchCollector` over one `MujocoTaskEnv` with `--rows` rows
  (whole-episode batches, θ sampled per row; the direct stepper; rows past their
  quota frozen), counting only the steps the batches keep;
- ours-1b (HalfCheetah): the same with the batch stepper (`stepper="batch"`);
- ours-2t: the same env (stepper `auto`) stepping its rows on 2 threads (MuJoCo releases the GIL);
- ours-2p: the same env with its rows split between this process and one worker
  process (`num_processes=2`, shared memory);
- ours-2: the same rows split over a TorchRL `ParallelEnv` of 2 workers.
Steps/s and ratios to `torchrl` and to `raw`.

End to end (`--train-iterations` TRPO iterations at batch 12,500 on HalfCheetah):
ours (`FPOTrainer`, Naive, the half_cheetah_sre config: 25 rows, one process; steps/s of the TRPO batches
over collection + update, and over the whole iteration with the J estimate)
beside sb3-contrib's TRPO (one env, the same (100, 100) networks, n_steps
12,500) and tianshou's TRPO (the settings of its MuJoCo example, 16 envs in one process, 12,500 steps
per update) when the `bench` extra is installed (`pip install -e '.[bench]'`); `--repeats` rounds,
the median of each.

The share of ours-1's time spent in the physics (timed inside it, on the states its policy visits)
bounds how close to the bare physics this collection can come: the rest is per collector step
(TorchRL's rollout, the policy module, the batch's tensors).
Writes ``<out>.md`` and ``<out>.json`` (default ``benchmarks/results/collection``).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torchrl.collectors import Collector
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

from torchrl_fpo.collectors import EpisodeBatchCollector
from torchrl_fpo.envs import make_env
from torchrl_fpo.models import make_actor
from torchrl_fpo.runs import provenance

ROOT = Path(__file__).resolve().parents[1]

TASKS = {"HalfCheetah-v5": "half_cheetah_sre", "Ant-v5": "ant_sre"}


def physics(env_id: str, steps: int, threads: int = 1) -> float:
    """The physics alone: ``mj_step(nstep=frame_skip)`` + ``mj_rnePostConstraint`` (what one env step
    simulates) under random controls, no policy, no observation; on ``threads`` threads, each with its
    own env, all together (MuJoCo releases the GIL). Steps/s: a ceiling for any collector on the CPU it runs on."""
    import threading

    import mujoco

    envs = [gym.make(env_id).unwrapped for _ in range(threads)]
    per = -(-steps // threads)

    def run(env, seed):
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        m, d, low, high = env.model, env.data, env.action_space.low, env.action_space.high
        for i in range(per):
            d.ctrl[:] = rng.uniform(low, high)
            mujoco.mj_step(m, d, nstep=env.frame_skip)
            mujoco.mj_rnePostConstraint(m, d)
            if (i + 1) % 500 == 0:
                env.reset(seed=seed + i)

    workers = [threading.Thread(target=run, args=(e, k)) for k, e in enumerate(envs)]
    t = time.perf_counter()
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    return per * threads / (time.perf_counter() - t)


def physics_batch(env_id: str, steps: int, rows: int) -> float:
    """The physics of ``rows`` envs stepped together in one ``mujoco.batch.Batch`` (one thread): ``step`` with
    ``nstep=frame_skip`` per env step under random controls, no policy, no ``mj_rnePostConstraint`` (the batch
    has none: HalfCheetah needs nothing it computes, Ant's observation does). Steps/s over all rows."""
    import mujoco
    import mujoco.batch

    env = gym.make(env_id).unwrapped
    batch = mujoco.batch.Batch(env.model, rows, nthread=1)
    ctrl, state = batch.bind("ctrl"), batch.state
    spec, rng = mujoco.mjtState.mjSTATE_INTEGRATION, np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high
    for i in range(rows):  # each row from a gymnasium reset state
        env.reset(seed=i)
        mujoco.mj_getState(env.model, env.data, state[i], spec)
    per = -(-steps // rows)
    t = time.perf_counter()
    for _ in range(per):
        ctrl[:] = rng.uniform(low, high, size=ctrl.shape)
        batch.step(nstep=env.frame_skip)
    return per * rows / (time.perf_counter() - t)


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
    col = Collector(
        env,
        actor,
        frames_per_batch=1000,
        total_frames=-1,
        max_frames_per_traj=500,
        auto_register_policy_transforms=False,
    )
    it = iter(col)
    next(it)  # warm-up
    n, t = 0, time.perf_counter()
    while n < steps:
        n += next(it).numel()
    rate = n / (time.perf_counter() - t)
    col.shutdown()
    return rate


class _PhysicsClock:
    """Stands in for the ``mujoco`` module inside the direct steppers and adds up the seconds their
    ``mj_step`` / ``mj_rnePostConstraint`` calls take (one process, one thread)."""

    def __init__(self, mujoco):
        self._mujoco, self.seconds = mujoco, 0.0

    def __getattr__(self, name):
        return getattr(self._mujoco, name)

    def mj_step(self, m, d, nstep=1):
        t = time.perf_counter()
        self._mujoco.mj_step(m, d, nstep=nstep)
        self.seconds += time.perf_counter() - t

    def mj_rnePostConstraint(self, m, d):
        t = time.perf_counter()
        self._mujoco.mj_rnePostConstraint(m, d)
        self.seconds += time.perf_counter() - t


class _NoPhysics(_PhysicsClock):
    """Stands in for the ``mujoco`` module inside the direct steppers with ``mj_step`` / ``mj_rnePostConstraint``
    doing nothing: the collection then costs only what lies around the physics (the policy, observations and
    rewards, TorchRL's step machinery), which bounds how close to the bare physics it can come."""

    def mj_step(self, m, d, nstep=1):
        pass

    def mj_rnePostConstraint(self, m, d):
        pass


def without_physics(task: str, rows: int, steps: int, actor_sd) -> float:
    """ours-1's steps/s with the physics calls skipped (the rows stay at their reset states, so every episode
    runs to the horizon)."""
    from torchrl_fpo.envs.mujoco import steppers

    stub = _NoPhysics(steppers.mujoco)
    steppers.mujoco = stub
    try:
        return ours(task, rows, 1, steps, actor_sd, stepper="direct")
    finally:
        steppers.mujoco = stub._mujoco


def physics_share(task: str, rows: int, steps: int, actor_sd) -> dict:
    """ours-1 with the physics calls inside it timed: the share of the collection's time spent in MuJoCo on
    the states the policy visits, the steps/s of that physics alone, and the seconds per collector step
    (one step of all rows) spent outside it: the bound on how close to the physics this collection can come."""
    from torchrl_fpo.envs.mujoco import steppers

    clock = _PhysicsClock(steppers.mujoco)
    steppers.mujoco = clock
    try:
        env, _ = make_env(task, rows, seed=0, num_workers=1, num_threads=1, num_processes=1, stepper="direct")
        actor = make_actor(env, hidden=(100, 100), activation="relu")
        actor.load_state_dict(actor_sd)
        col = EpisodeBatchCollector(env, actor, batch_size=rows * 500, horizon=500)
        col.collect()  # warm-up
        clock.seconds, n = 0.0, 0
        t = time.perf_counter()
        while n < steps:
            n += col.collect().shape[0]
        elapsed = time.perf_counter() - t
        col.shutdown()
        env.close()
    finally:
        steppers.mujoco = clock._mujoco
    return {"share": clock.seconds / elapsed, "physics_steps_per_s": n / clock.seconds, "steps_per_s": n / elapsed}


def ours(
    task: str,
    rows: int,
    workers: int,
    steps: int,
    actor_sd,
    threads: int = 1,
    processes: int = 1,
    stepper: str = "auto",
) -> float:
    env, _ = make_env(
        task, rows, seed=0, num_workers=workers, num_threads=threads, num_processes=processes, stepper=stepper
    )
    actor = make_actor(env, hidden=(100, 100), activation="relu")
    actor.load_state_dict(actor_sd)
    col = EpisodeBatchCollector(env, actor, batch_size=rows * 500, horizon=500)
    col.collect()  # warm-up (and worker start-up)
    n, t = 0, time.perf_counter()
    while n < steps:
        n += col.collect().shape[0]
    rate = n / (time.perf_counter() - t)
    col.shutdown()
    if not env.is_closed:
        env.close()  # stop ParallelEnv workers before the next measurement
    return rate


def train_ours(iterations: int) -> dict:
    from omegaconf import OmegaConf

    from torchrl_fpo.runs import compose_train_config
    from torchrl_fpo.runs.lifecycle import run

    cfg = compose_train_config(
        ROOT / "recipes" / "config",
        [
            "env=half_cheetah_sre",
            "method=naive",
            f"iterations={iterations}",
            "progress=false",
            "final_eval.rollouts_per_node=1",
        ],
    )
    import tempfile

    out = Path(tempfile.mkdtemp(prefix="collection_bench_ours_"))  # a fresh run each round (an old folder would
    run(cfg, out)  # be read back as finished, not measured)
    import csv

    rows = list(csv.DictReader(open(out / "metrics.csv")))
    steps = sum(float(r["batch_steps"]) for r in rows)
    train_s = sum(float(r["collect_s"]) + float(r["update_s"]) for r in rows)
    total_s = sum(float(r["collect_s"]) + float(r["update_s"]) + float(r["eval_s"]) for r in rows)
    return {
        "ours_train_steps_per_s": steps / train_s,
        "ours_with_eval_steps_per_s": steps / total_s,
        "num_envs": OmegaConf.to_container(cfg.env, resolve=True)["num_envs"],
    }


def train_sb3(iterations: int) -> float | None:
    try:
        from sb3_contrib import TRPO
    except ImportError:
        return None
    env = gym.make("HalfCheetah-v5", max_episode_steps=500)
    model = TRPO(
        "MlpPolicy",
        env,
        n_steps=12_500,
        batch_size=12_500,
        target_kl=0.01,
        seed=0,
        verbose=0,
        policy_kwargs=dict(net_arch=dict(pi=[100, 100], vf=[100, 100])),
        device="cpu",
    )
    t = time.perf_counter()
    model.learn(total_timesteps=iterations * 12_500)
    return iterations * 12_500 / (time.perf_counter() - t)


def train_tianshou(iterations: int) -> dict | None:
    """tianshou's TRPO with the settings of its MuJoCo example (``examples/mujoco/mujoco_trpo.py``: 64 × 64 tanh
    networks, orthogonal initialisation, initial log-std −0.5, 16 training envs with observation normalisation,
    GAE λ 0.95, 20 critic steps per batch, advantage normalisation, return scaling), all envs in one process
    (``DummyVectorEnv``), at our batch: 12,500 steps per update, the horizon 500. Times collection + update
    over ``iterations`` batches (its trainer, no test episodes). ``None`` if tianshou is not installed."""
    try:
        from tianshou.algorithm import TRPO
        from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
        from tianshou.algorithm.optim import AdamOptimizerFactory
        from tianshou.data import Collector, CollectStats, VectorReplayBuffer
        from tianshou.env import DummyVectorEnv, VectorEnvNormObs
        from tianshou.trainer import OnPolicyTrainerParams
        from tianshou.utils.net.common import Net
        from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic
    except ImportError:
        return None
    from torch.distributions import Independent, Normal

    num_envs, batch = 16, 12_500
    make = lambda: gym.make("HalfCheetah-v5", max_episode_steps=500)  # noqa: E731
    envs = VectorEnvNormObs(DummyVectorEnv([make for _ in range(num_envs)]))
    envs.seed(0)
    torch.manual_seed(0)
    probe = make()
    obs_shape, act_shape = probe.observation_space.shape, probe.action_space.shape
    actor = ContinuousActorProbabilistic(
        preprocess_net=Net(state_shape=obs_shape, hidden_sizes=[64, 64], activation=torch.nn.Tanh),
        action_shape=act_shape,
        unbounded=True,
    )
    critic = ContinuousCritic(
        preprocess_net=Net(state_shape=obs_shape, hidden_sizes=[64, 64], activation=torch.nn.Tanh)
    )
    torch.nn.init.constant_(actor.sigma_param, -0.5)
    for m in list(actor.modules()) + list(critic.modules()):
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.orthogonal_(m.weight, gain=np.sqrt(2))
            torch.nn.init.zeros_(m.bias)
    for m in actor.mu.modules():
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.zeros_(m.bias)
            m.weight.data.copy_(0.01 * m.weight.data)
    policy = ProbabilisticActorPolicy(
        actor=actor,
        dist_fn=lambda ls: Independent(Normal(*ls), 1),
        action_scaling=True,
        action_bound_method="clip",
        action_space=probe.action_space,
    )
    algorithm = TRPO(
        policy=policy,
        critic=critic,
        optim=AdamOptimizerFactory(lr=1e-3),
        gamma=0.99,
        gae_lambda=0.95,
        return_scaling=True,
        advantage_normalization=True,
        optim_critic_iters=20,
        max_kl=0.01,
        backtrack_coeff=0.8,
        max_backtracks=10,
    )
    per_env = -(-batch // num_envs) + 1
    collector = Collector[CollectStats](
        algorithm, envs, VectorReplayBuffer(per_env * num_envs, num_envs), exploration_noise=True
    )
    params = OnPolicyTrainerParams(
        training_collector=collector,
        test_collector=None,
        max_epochs=1,
        epoch_num_steps=iterations * batch,
        collection_step_num_env_steps=batch,
        batch_size=None,
        update_step_num_repetitions=1,
        verbose=False,
        show_progress=False,
        test_in_training=False,
    )
    t = time.perf_counter()
    algorithm.run_training(params)
    elapsed = time.perf_counter() - t
    steps = int(collector.collect_step)
    envs.close()
    return {"steps_per_s": steps / elapsed, "steps": steps, "num_envs": num_envs}


def _provenance_line(prov: dict, load: tuple[float, float, float]) -> str:
    v = prov["versions"]
    return (
        f"Commit {prov['git_commit']} (uncommitted changes: {prov['git_dirty']}); torch {v['torch']}, torchrl "
        f"{v['torchrl']}, mujoco {v['mujoco']}, gymnasium {v['gymnasium']}, sb3-contrib {v['sb3-contrib']}, "
        f"tianshou {v['tianshou']}; Python {prov['python']}; {prov['cpu_count']} CPUs ({prov['cpu']}); "
        f"load average {load[0]:.2f} at the start; one torch thread."
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=list(TASKS), choices=list(TASKS))
    p.add_argument(
        "--out",
        default=str(ROOT / "benchmarks" / "results" / "collection"),
        help="output prefix (writes <out>.md and <out>.json)",
    )
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--rows", type=int, default=26)
    p.add_argument("--repeats", type=int, default=3, help="rounds over all variants; the table gives medians")
    # end to end uses the env config as it is (half_cheetah_sre: 25 rows, one process, one thread)
    p.add_argument("--train-iterations", type=int, default=3, help="0 skips the end-to-end comparison")
    p.add_argument(
        "--from-json",
        metavar="JSON",
        help="measure nothing: write the page of a saved run (its .json) "
        "to <out>.md, e.g. after a change of the page's layout",
    )
    args = p.parse_args(argv)
    if args.from_json:
        saved = json.loads(Path(args.from_json).read_text())
        missing = [k for k in ("results", "end_to_end", "command", "provenance") if k not in saved]
        if missing:
            p.error(f"--from-json: {args.from_json} is not a saved run of this benchmark (missing {missing})")
        measured = p.parse_args(shlex.split(saved["command"])[2:])  # the settings the run was measured with
        for key in ("rows", "repeats", "steps", "train_iterations"):
            saved.setdefault(key, getattr(measured, key))
        page = render(saved)
        Path(args.out).with_suffix(".md").write_text(page)
        print(page)
        return
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    torch.set_num_threads(1)
    # at the start: the tree the measured code was imported from, and the reference implementations' versions
    prov = provenance(ROOT, extra_packages=("stable-baselines3", "sb3-contrib", "tianshou"))
    load = os.getloadavg()
    results = []
    for env_id in args.envs:
        torch.manual_seed(0)
        probe, _ = make_env(TASKS[env_id], 1, seed=0)
        actor = make_actor(probe, hidden=(100, 100), activation="relu")
        sd, task = actor.state_dict(), TASKS[env_id]
        variants = {
            "physics": lambda: physics(env_id, args.steps),
            "physics-2t": lambda: physics(env_id, args.steps, threads=2),
            "physics-batch": lambda: physics_batch(env_id, args.steps, args.rows),
            "raw": lambda: raw(env_id, actor, args.steps),
            "torchrl": lambda: torchrl_collector(env_id, actor, args.steps),
            "ours-1": lambda: ours(task, args.rows, 1, args.steps, sd, stepper="direct"),
            "share": lambda: physics_share(task, args.rows, args.steps, sd),
            "no-physics": lambda: without_physics(task, args.rows, args.steps, sd),
            "ours-2t": lambda: ours(task, args.rows, 1, args.steps, sd, threads=2),
            "ours-2p": lambda: ours(task, args.rows, 1, args.steps, sd, processes=2),
            "ours-2": lambda: ours(task, args.rows, 2, args.steps, sd),
        }
        if env_id == "HalfCheetah-v5":  # the batch stepper: HalfCheetah only (Ant needs mj_rnePostConstraint)
            variants["ours-1b"] = lambda: ours(task, args.rows, 1, args.steps, sd, stepper="batch")
        # round robin: a slow spell of the (shared, virtual) machine hits every variant alike
        runs = {k: [] for k in variants}
        for _ in range(args.repeats):
            for k, f in variants.items():
                runs[k].append(f())
        shares = runs.pop("share")
        r = {
            "env": env_id,
            **{k: float(np.median(v)) for k, v in runs.items()},
            "runs": runs,
            "physics_share": float(np.median([x["share"] for x in shares])),
            "physics_in_ours_steps_per_s": float(np.median([x["physics_steps_per_s"] for x in shares])),
            "share_runs": shares,
        }
        r["auto_stepper"] = probe.base_env.stepper
        results.append(r)
        print(r, flush=True)
    end_to_end = {}
    if args.train_iterations > 0:
        rounds = []
        for _ in range(args.repeats):  # round robin, as above
            r = train_ours(args.train_iterations)
            r["sb3_contrib_trpo_steps_per_s"] = train_sb3(args.train_iterations)
            ts = train_tianshou(args.train_iterations)
            r["tianshou_trpo_steps_per_s"] = ts["steps_per_s"] if ts else None
            rounds.append(r)
            print(r, flush=True)
        end_to_end = {
            k: (float(np.median([r[k] for r in rounds])) if rounds[0][k] is not None else None) for k in E2E_KEYS
        }
        end_to_end.update(num_envs=rounds[0]["num_envs"], rounds=rounds)
    cmd = shlex.join(["python", "benchmarks/collection.py", *(argv if argv is not None else sys.argv[1:])])
    saved = {
        "results": results,
        "end_to_end": end_to_end,
        "command": cmd,
        "provenance": prov,
        "load_average_at_start": load,
        "rows": args.rows,
        "repeats": args.repeats,
        "steps": args.steps,
        "train_iterations": args.train_iterations,
    }
    _write(saved, Path(args.out))


E2E_KEYS = (
    "ours_train_steps_per_s",
    "ours_with_eval_steps_per_s",
    "sb3_contrib_trpo_steps_per_s",
    "tianshou_trpo_steps_per_s",
)


def _paired(runs: dict, a: str, b: str) -> float:
    """The median over rounds of ``runs[a][i] / runs[b][i]``: a ratio taken within each round, so that a
    slow spell of the machine, which hits both sides of one round alike, cancels."""
    return float(np.median([x / y for x, y in zip(runs[a], runs[b])]))


def render(saved: dict) -> str:
    """The results page (markdown) of a saved run (the ``.json`` :func:`main` writes)."""
    results, end_to_end, rows, cmd = saved["results"], saved["end_to_end"], saved["rows"], saved["command"]
    ours_keys = ("ours-1", "ours-2t", "ours-2p", "ours-2", "ours-1b")
    per_round = {}  # each env's rounds, with the best of our layouts and the ceiling of the direct collection
    for r in results:
        runs = r["runs"]
        per_round[r["env"]] = {
            **runs,
            "best-ours": [max(runs[k][i] for k in ours_keys if k in runs) for i in range(len(runs["ours-1"]))],
            "ceiling": [1.0 / (1.0 / p + 1.0 / q) for p, q in zip(runs["physics"], runs["no-physics"])],
        }
    lines = [
        "| env | raw gymnasium (steps/s) | TorchRL Collector, one GymEnv | ours: 1 process, 1 thread | "
        "ours: 2 threads | ours: 2 processes | ours: ParallelEnv, 2 workers | best ours / TorchRL | "
        "best ours / raw |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        runs = per_round[r["env"]]
        lines.append(
            f"| {r['env']} | {r['raw']:.0f} | {r['torchrl']:.0f} | {r['ours-1']:.0f} | {r['ours-2t']:.0f} | "
            f"{r['ours-2p']:.0f} | {r['ours-2']:.0f} | {_paired(runs, 'best-ours', 'torchrl'):.2f} | "
            f"{_paired(runs, 'best-ours', 'raw'):.2f} |"
        )
    lines += [
        "",
        "| env | physics alone, 1 thread (steps/s) | physics alone, 2 threads | 2 threads / 1 | "
        "1-thread physics / TorchRL Collector | best ours / 1-thread physics | physics inside ours-1: share of "
        "its time | physics inside ours-1 (steps/s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        runs = per_round[r["env"]]
        lines.append(
            f"| {r['env']} | {r['physics']:.0f} | {r['physics-2t']:.0f} | "
            f"{_paired(runs, 'physics-2t', 'physics'):.2f} | {_paired(runs, 'physics', 'torchrl'):.2f} | "
            f"{_paired(runs, 'best-ours', 'physics'):.2f} | {r['physics_share']:.2f} | "
            f"{r['physics_in_ours_steps_per_s']:.0f} |"
        )
    lines += [
        "",
        "| env | ours-1 without the physics (steps/s) | its time per step of all rows (ms) | ceiling: 1-thread "
        "physics plus that time, / 1-thread physics | ours-1 / 1-thread physics |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        runs = per_round[r["env"]]
        rest = 1.0 / r["no-physics"]  # seconds per row-step outside the physics
        lines.append(
            f"| {r['env']} | {r['no-physics']:.0f} | {1000 * rest * rows:.2f} | "
            f"{_paired(runs, 'ceiling', 'physics'):.2f} | {_paired(runs, 'ours-1', 'physics'):.2f} |"
        )
    lines += [
        "",
        f"| env | physics in one mujoco.batch.Batch of {rows} rows, 1 thread (steps/s) | / 1-thread "
        "physics | ours-1, direct stepper | ours-1, batch stepper | batch / direct | stepper `auto` picks |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        runs, b = per_round[r["env"]], r.get("ours-1b")
        batch, ratio_b = (
            (f"{b:.0f}", f"{_paired(runs, 'ours-1b', 'ours-1'):.2f}") if b else ("– (no batch stepper)", "–")
        )
        lines.append(
            f"| {r['env']} | {r['physics-batch']:.0f} | {_paired(runs, 'physics-batch', 'physics'):.2f} | "
            f"{r['ours-1']:.0f} | {batch} | {ratio_b} | {r['auto_stepper']} |"
        )
    if end_to_end:
        rounds = end_to_end["rounds"]
        lines += [
            "",
            "| end to end, HalfCheetah, batch 12,500 | steps/s | ratio to sb3-contrib TRPO | ratio to "
            "tianshou TRPO | ratio to the faster of the two |",
            "|---|---|---|---|---|",
        ]

        def ratio(key, ref):
            if ref is None:
                return "–"
            return f"{np.median([r[key] / r[ref] for r in rounds]):.2f}"

        def faster(key):
            refs = [k for k in ("sb3_contrib_trpo_steps_per_s", "tianshou_trpo_steps_per_s") if end_to_end[k]]
            if not refs:
                return "–"
            return f"{np.median([r[key] / max(r[k] for k in refs) for r in rounds]):.2f}"

        sb3 = "sb3_contrib_trpo_steps_per_s" if end_to_end["sb3_contrib_trpo_steps_per_s"] else None
        ts = "tianshou_trpo_steps_per_s" if end_to_end["tianshou_trpo_steps_per_s"] else None
        for key, label in (
            ("ours_train_steps_per_s", "ours: collection + TRPO update"),
            ("ours_with_eval_steps_per_s", "ours: the whole iteration, J estimate included"),
            ("sb3_contrib_trpo_steps_per_s", "sb3-contrib TRPO (one env, 100 × 100 networks)"),
            ("tianshou_trpo_steps_per_s", "tianshou TRPO (its MuJoCo example's settings, 16 envs in one process)"),
        ):
            x = end_to_end[key]
            lines.append(
                f"| {label} | {x:.0f} | {ratio(key, sb3)} | {ratio(key, ts)} | {faster(key)} |"
                if x
                else f"| {label} | not installed (`pip install -e '.[bench]'`) | – | – | – |"
            )
    note = (
        f"\n{rows} rows for ours; each steps/s figure the median of {saved['repeats']} rounds over all variants, "
        f"each measurement at least {saved['steps']} steps; each ratio the median over rounds of the ratio within "
        f"a round (a slow spell of the machine hits both sides of a round alike); end to end, "
        f"{saved['train_iterations']} iterations per system per round. *Physics inside ours-1*: the seconds its "
        f"`mj_step` / `mj_rnePostConstraint` calls take, timed inside the collection, over its wall time. "
        f"*Without the physics*: ours-1 with `mj_step` / `mj_rnePostConstraint` skipped (the rows stay at their "
        f"reset states), what the collection costs around the physics; the bare physics plus that cost is the "
        f"ceiling of a collection built this way (policy, observations, TorchRL's step machinery). "
        f"Command: `{cmd}`\n\n{_provenance_line(saved['provenance'], saved['load_average_at_start'])}\n"
    )
    return "\n".join(lines) + "\n" + note


def _write(saved: dict, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(saved, indent=2))
    page = render(saved)
    out.with_suffix(".md").write_text(page)
    print(page)


if __name__ == "__main__":
    main()
