"""Our TRPO against sb3-contrib's on the standard MuJoCo tasks, one sweep, one machine, one commit.

    python benchmarks/trpo_mujoco.py --tasks HalfCheetah-v5 Ant-v5 --seeds 0 1 2 --steps 1000000 --jobs 2

Systems, each trained for ``--steps`` env steps, one torch thread, one process per run:
- ``ours``: ``recipes/train.py env=<half_cheetah|ant> method=naive`` with the default ``optimizer`` (trpo) and
``model`` groups
  (observation normalisation, an initial log-std of −1, a critic that sees the time left, GAE λ 0.95,
  no bootstrap at the horizon), stepped by our batched MuJoCo env, in the recipe's own loop (``FPOTrainer``);
- ``ours_rllab``: the same with ``optimizer=trpo_rllab model=rllab`` (the paper's settings);
- ``sb3``: sb3-contrib's ``TRPO`` with rl-zoo's MuJoCo hyperparameters (``VecNormalize`` of
  observations and rewards, 2 envs × 1,024 steps per update, GAE λ 0.95, 20 critic epochs of
  minibatch 128 at lr 1e-3, 25 CG steps, damping 0.1, target KL 0.04 on HalfCheetah and 0.01 on Ant;
  its default 64×64 tanh networks).

One evaluation protocol for every system: every ``--eval-every`` env steps and at the end, the
deterministic policy (the Gaussian's mean, clipped to the action space; sb3: ``predict(...,
deterministic=True)`` on the normalised observation) runs 10 episodes of the gymnasium env (its own
1,000-step limit) from fixed seeds; the score is the mean episode return. The evaluation's time is
excluded from the wall time, which is the training process's own time (collection and updates, and
for ours the recipe's J estimates). Steps/s = env steps / wall time.

Each run writes ``<out>/<task>/<system>/seed<k>.json``; a finished run is kept, an unfinished one
restarts. The report (``<out>.md``, learning-curve plots ``<out>_<task>.png``: median and
quartiles over seeds) covers every run present.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from torchrl_fpo.runs import provenance

ROOT = Path(__file__).resolve().parents[1]

TASKS = {"HalfCheetah-v5": "half_cheetah", "Ant-v5": "ant"}
SYSTEMS = ("ours", "ours_rllab", "sb3")
EVAL_EPISODES = 10
EVAL_SEED = 1_000_000  # episode k of an evaluation starts from seed EVAL_SEED + k, for every system


def evaluate(act, env_id: str) -> float:
    """Mean return of ``EVAL_EPISODES`` episodes of ``act(obs) -> action`` (clipped to the action space)."""
    env = gym.make(env_id)
    low, high = env.action_space.low, env.action_space.high
    total = 0.0
    for k in range(EVAL_EPISODES):
        obs, _ = env.reset(seed=EVAL_SEED + k)
        done = False
        while not done:
            obs, r, term, trunc, _ = env.step(np.clip(act(obs), low, high))
            total += float(r)
            done = term or trunc
    env.close()
    return total / EVAL_EPISODES


class _Curve:
    """Evaluations at every ``every`` env steps, their time kept apart from the training time."""

    def __init__(self, env_id: str, every: int):
        self.env_id, self.every = env_id, every
        self.points: list[tuple[int, float]] = []
        self.eval_s = 0.0
        self.next = every

    def maybe(self, steps: int, act, final: bool = False) -> None:
        if steps >= self.next or final:
            t = time.perf_counter()
            self.points.append((int(steps), evaluate(act, self.env_id)))
            self.eval_s += time.perf_counter() - t
            while self.next <= steps:
                self.next += self.every


def train_ours(env_id: str, seed: int, steps: int, every: int, overrides=()) -> dict:
    """``recipes/train.py env=<task> method=naive`` plus ``overrides`` (e.g. ``optimizer=ppo``) for ``steps`` env
    steps in the recipe's own loop, the deterministic policy evaluated every ``every`` steps."""
    from omegaconf import OmegaConf

    from torchrl_fpo.runs import compose_train_config
    from torchrl_fpo.runs.build import build

    task = TASKS[env_id]
    config_dir = ROOT / "recipes" / "config"
    probe = compose_train_config(config_dir, [f"env={task}"])
    iterations = 2 * math.ceil(steps / int(probe.batch_size))  # an upper bound: the loop stops at `steps`
    cfg = compose_train_config(
        config_dir,
        [
            f"env={task}",
            "method=naive",
            f"seed={seed}",
            f"iterations={iterations}",
            f"eval_every={iterations}",
            "progress=false",
            "threads=1",
            "output_dir=unused",
            *overrides,
        ],
    )
    built = build(cfg)
    trainer, actor = built.trainer, built.actor
    head = actor.module[0]  # writes the Gaussian's loc / scale

    def act(obs):
        with torch.no_grad():
            td = {"observation": torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)}
            from tensordict import TensorDict

            return head(TensorDict(td, [1]))["loc"][0].numpy().astype(np.float64)

    curve = _Curve(env_id, every)
    start = time.perf_counter()
    trainer.start()
    env_steps = 0
    while env_steps < steps:
        row = trainer.step()
        env_steps = row["env_steps"]
        curve.maybe(env_steps, act)
    wall = time.perf_counter() - start - curve.eval_s
    if not curve.points or curve.points[-1][0] != env_steps:
        curve.maybe(env_steps, act, final=True)
    trainer.shutdown()
    return {
        "env_steps": env_steps,
        "iterations": trainer.iteration,
        "wall_s": wall,
        "curve": curve.points,
        "config": {
            "optimizer": OmegaConf.to_container(cfg.optimizer),
            "model": OmegaConf.to_container(cfg.model),
            "batch_size": int(cfg.batch_size),
            "num_envs": int(cfg.num_envs),
            "policy": OmegaConf.to_container(cfg.env.policy),
            "critic": OmegaConf.to_container(cfg.env.critic),
        },
    }


def sb3_hyperparameters(env_id: str) -> dict:
    """rl-zoo's TRPO settings for the MuJoCo tasks (its hyperparams/trpo.yml, the v4 entries)."""
    return dict(
        n_envs=2,
        n_steps=1024,
        batch_size=128,
        gamma=0.99,
        gae_lambda=0.95,
        sub_sampling_factor=1,
        cg_max_steps=25,
        cg_damping=0.1,
        n_critic_updates=20,
        learning_rate=1e-3,
        target_kl=0.04 if env_id.startswith("HalfCheetah") else 0.01,
        normalize=True,
    )


def learn_sb3(model, env, env_id: str, steps: int, every: int) -> tuple[float, "_Curve"]:
    """Trains an sb3 ``model`` on its ``VecNormalize`` ``env`` for ``steps`` steps, the deterministic policy evaluated
    every ``every`` steps and at the end; returns the wall time without the evaluations, and the curve."""
    from stable_baselines3.common.callbacks import BaseCallback

    curve = _Curve(env_id, every)

    def act(obs):
        a, _ = model.predict(env.normalize_obs(obs[None]), deterministic=True)
        return a[0]

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            curve.maybe(self.num_timesteps, act)
            return True

    start = time.perf_counter()
    model.learn(total_timesteps=steps, callback=Evaluate())
    wall = time.perf_counter() - start - curve.eval_s
    if not curve.points or curve.points[-1][0] != model.num_timesteps:
        curve.maybe(model.num_timesteps, act, final=True)
    env.close()
    return wall, curve


def train_sb3(env_id: str, seed: int, steps: int, every: int) -> dict:
    from sb3_contrib import TRPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    hp = sb3_hyperparameters(env_id)
    env = VecNormalize(make_vec_env(env_id, n_envs=hp["n_envs"], seed=seed), gamma=hp["gamma"])
    kwargs = {k: v for k, v in hp.items() if k not in ("n_envs", "normalize")}
    model = TRPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kwargs)
    wall, curve = learn_sb3(model, env, env_id, steps, every)
    return {
        "env_steps": int(model.num_timesteps),
        "iterations": int(model.num_timesteps // (hp["n_envs"] * hp["n_steps"])),
        "wall_s": wall,
        "curve": curve.points,
        "config": hp,
    }


TRAINERS = {
    "ours": lambda *a: train_ours(*a),
    "ours_rllab": lambda *a: train_ours(*a, overrides=["optimizer=trpo_rllab", "model=rllab"]),
    "sb3": lambda *a: train_sb3(*a),
}


def one(env_id: str, system: str, seed: int, steps: int, every: int, path: Path, trainers=None) -> None:
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    res = (trainers or TRAINERS)[system](env_id, seed, steps, every)
    res.update(
        task=env_id,
        system=system,
        seed=seed,
        final_return=res["curve"][-1][1],
        steps_per_s=res["env_steps"] / res["wall_s"],
        budget=steps,
        provenance=provenance(ROOT),
    )
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(res, indent=1))
    os.replace(tmp, path)


def _load(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(out.glob("*/*/seed*.json"))]


def report(
    out: Path,
    commands: list[str],
    title: str = "TRPO on the standard MuJoCo tasks: ours against sb3-contrib",
    systems=SYSTEMS,
    script: str = "benchmarks/trpo_mujoco.py",
    peers=("sb3",),
) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = _load(out)
    prov = provenance(ROOT)
    lines = [
        f"# {title}",
        "",
        f"Generated by `python {script} --report-only` at commit `{prov['git_commit']}` from the runs "
        f"under `{out.name}/` ({prov['cpu']}, {os.cpu_count()} CPUs; "
        f"torch {prov['versions']['torch']}, mujoco {prov['versions']['mujoco']}, gymnasium "
        f"{prov['versions']['gymnasium']}). Final return: the deterministic policy's mean return over "
        f"{EVAL_EPISODES} episodes at the end of training (the same protocol for every system). Wall time: "
        "training only (the evaluations excluded), one torch thread per run, runs two at a time on the 2 CPUs. "
        "Each run's JSON holds its learning curve and settings; a row with fewer seeds than the command asks for "
        "is an unfinished seed set. The runs were made by:",
        "",
        "```bash",
        *commands,
        "```",
        "",
        "| task | system | seeds | env steps | final return, median | quartiles | per seed | steps/s (median) "
        "| wall s (median) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for task in TASKS:
        fig, ax = plt.subplots(figsize=(6, 4))
        for system in systems:
            rs = [r for r in runs if r["task"] == task and r["system"] == system]
            if not rs:
                continue
            final = np.array([r["final_return"] for r in rs])
            q1, med, q3 = np.percentile(final, [25, 50, 75])
            lines.append(
                f"| {task} | {system} | {len(rs)} | {int(np.median([r['env_steps'] for r in rs])):,} | "
                f"{med:.0f} | {q1:.0f} – {q3:.0f} | {', '.join(f'{v:.0f}' for v in final)} | "
                f"{np.median([r['steps_per_s'] for r in rs]):.0f} | {np.median([r['wall_s'] for r in rs]):.0f} |"
            )
            grid = np.linspace(0, min(r["curve"][-1][0] for r in rs), 41)[1:]
            ys = np.array([np.interp(grid, *zip(*r["curve"])) for r in rs])
            lo, mid, hi = np.percentile(ys, [25, 50, 75], axis=0)
            ax.plot(grid, mid, label=f"{system} ({len(rs)} seeds)")
            ax.fill_between(grid, lo, hi, alpha=0.25)
        ax.set_xlabel("env steps")
        ax.set_ylabel(f"return (deterministic, {EVAL_EPISODES} episodes)")
        ax.set_title(task)
        ax.legend()
        fig.tight_layout()
        fig.savefig(f"{out}_{task}.png", dpi=110)
        plt.close(fig)
    lines += [
        "",
        f"Ours (the default settings) against {', '.join(peers)}, medians over the seeds of each:",
        "",
        "| task | peer | final return, ours / peer | wall time, ours / peer |",
        "|---|---|---|---|",
    ]
    for task in TASKS:
        for peer in peers:
            med = {s: [r for r in runs if r["task"] == task and r["system"] == s] for s in ("ours", peer)}
            if med["ours"] and med[peer]:
                ret = {s: np.median([r["final_return"] for r in rs]) for s, rs in med.items()}
                wall = {s: np.median([r["wall_s"] for r in rs]) for s, rs in med.items()}
                ratio = f"{ret['ours'] / ret[peer]:.2f}×" if ret["ours"] > 0 and ret[peer] > 0 else "– (a return ≤ 0)"
                lines.append(f"| {task} | {peer} | {ratio} | {wall['ours'] / wall[peer]:.2f}× |")
    commits = sorted({r["provenance"]["git_commit"] for r in runs if r.get("provenance")})
    unrecorded = sum(1 for r in runs if not r.get("provenance"))
    lines += [
        "",
        f"Runs' commits: {', '.join(f'`{c}`' for c in commits) or 'none recorded'}"
        + (f" ({unrecorded} runs from before the commit was recorded in their files)" if unrecorded else "")
        + ".",
    ]
    text = "\n".join(lines) + "\n"
    Path(f"{out}.md").write_text(text)
    return text


def main(
    argv=None,
    *,
    doc: str = __doc__,
    script: str = "benchmarks/trpo_mujoco.py",
    trainers=None,
    needs: dict | None = None,
    default_out: str = "trpo_mujoco",
    **report_options,
):
    """The sweep and its report; ``trainers`` (system -> ``train(env_id, seed, steps, every)``) and ``needs``
    (system -> the module it imports, named when missing) let another benchmark run other systems."""
    trainers = trainers or TRAINERS
    needs = {"sb3": "sb3_contrib"} if needs is None else needs
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    p.add_argument("--systems", nargs="+", default=list(trainers), choices=list(trainers))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--eval-every", type=int, default=100_000)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / default_out))
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--one", nargs=3, metavar=("TASK", "SYSTEM", "SEED"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    for name in ("steps", "eval_every", "jobs"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    out = Path(args.out)
    if args.one:
        task, system, seed = args.one
        path = out / task / system / f"seed{seed}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        one(task, system, int(seed), args.steps, args.eval_every, path, trainers)
        return
    for system in args.systems:
        if system in needs:
            try:
                __import__(needs[system])
            except ImportError:
                p.error(f"the {system} system needs the bench extra: pip install -e '.[bench]'")

    def launch(job):
        task, system, seed = job
        path = out / task / system / f"seed{seed}.json"
        if path.exists() and json.loads(path.read_text()).get("budget") == args.steps:
            return f"skip {path} (finished)"
        cmd = [
            sys.executable,
            str(ROOT / script),
            "--one",
            task,
            system,
            str(seed),
            "--steps",
            str(args.steps),
            "--eval-every",
            str(args.eval_every),
            "--out",
            str(out),
        ]
        t = time.perf_counter()
        log = out / task / system / f"seed{seed}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "w") as f:
            rc = subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})
        if rc != 0:
            raise RuntimeError(f"run failed ({rc}): {shlex.join(cmd)}; see {log}")
        return f"done {path} in {time.perf_counter() - t:.0f} s"

    if not args.report_only:
        # seed-major, so that every system has its first seeds before any has its last
        jobs = [(t, s, seed) for seed in args.seeds for t in args.tasks for s in args.systems]
        with ThreadPoolExecutor(args.jobs) as pool:
            for msg in pool.map(launch, jobs):
                print(msg, flush=True)
    log = out / "command.txt"
    commands = log.read_text().splitlines() if log.exists() else []
    if not args.report_only:
        cmd = f"python {script} " + shlex.join(sys.argv[1:] if argv is None else argv)
        commands = [c for c in commands if c != cmd] + [cmd]
        out.mkdir(parents=True, exist_ok=True)
        log.write_text("\n".join(commands) + "\n")
    print(report(out, commands, systems=list(trainers), script=script, **report_options))


if __name__ == "__main__":
    main()
