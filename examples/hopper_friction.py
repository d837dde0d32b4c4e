"""A MuJoCo task of your own: Hopper-v5 whose floor is, rarely, icy — FPO-UCB(S) against Naive.

    python examples/hopper_friction.py --iterations 30

θ is the floor's friction scale: 1 (the nominal floor) with probability 0.95, 0.1 (ice) with probability
0.05. ``MujocoModelFields(["geom_friction:floor:0"], scale=True)`` writes θ into each row's MuJoCo model
at its reset (the model-field adapter, no subclassing); the rows are ordinary TorchRL ``GymEnv`` s in a
``SerialEnv``. FPO's BO chooses ψ = P(ice) for each batch from the policy's state fingerprint; Naive
samples θ ~ p(θ). J is the p-weighted sum of the returns on both floors (enumeration). The policy reads
normalised observations (statistics updated once per batch). Prints J per iteration and the final table,
with the return on each floor.
"""

from __future__ import annotations

import argparse
from functools import partial

import torch
from torchrl.envs import DoubleToFloat, GymEnv, SerialEnv, TransformedEnv
from torchrl.envs.transforms import Compose

from torchrl_fpo import DiscreteVariable, SampleEnvVariable
from torchrl_fpo.adapters import MujocoModelFields, SetThetaAtReset
from torchrl_fpo.evaluation import ExpectedReturn
from torchrl_fpo.models import make_actor, make_critic, make_obs_norm
from torchrl_fpo.objectives import TRPOLoss
from torchrl_fpo.schedules import BOSchedule, NaiveSchedule
from torchrl_fpo.trainer import FPOTrainer

ICE, FLOOR = 0.1, 1.0


def make_hopper(horizon: int):
    """One Hopper-v5 whose floor friction follows its row's θ (the adapter), float32 observations."""
    return TransformedEnv(
        GymEnv("Hopper-v5", max_episode_steps=horizon),
        Compose(SetThetaAtReset(MujocoModelFields(["geom_friction:floor:0"], scale=True)), DoubleToFloat()),
    )


def train(method: str, iterations: int, rows: int, batch_size: int, horizon: int, seed: int) -> FPOTrainer:
    """Trains one policy; returns the trainer (``history``: the metrics rows; ``env``: the rows)."""
    torch.manual_seed(seed)
    variable = DiscreteVariable([ICE, FLOOR], [0.05, 0.95], rare_index=0)
    env = TransformedEnv(SerialEnv(rows, partial(make_hopper, horizon)), SampleEnvVariable(variable, seed=seed))
    env.set_seed(seed)
    norm = make_obs_norm(env, True)
    actor = make_actor(env, hidden=(64, 64), activation="tanh", init_log_std=-0.5, obs_norm=norm)
    loss = TRPOLoss(actor, make_critic(env, obs_norm=norm), max_kl=0.01, lmbda=0.95)
    evaluator = ExpectedReturn(
        lambda b: SerialEnv(b, partial(make_hopper, horizon)),
        variable,
        max_steps=horizon,
        rollouts_per_node=3,
        seed=seed + 1,
    )
    schedule = (
        BOSchedule(variable, seed=seed, num_restarts=4, raw_samples=128)
        if method == "fpo_ucb_s"
        else NaiveSchedule(variable)
    )
    trainer = FPOTrainer(
        env=env,
        actor=actor,
        loss=loss,
        schedule=schedule,
        evaluator=evaluator,
        iterations=iterations,
        batch_size=batch_size,
        horizon=horizon,
        progress=False,
        seed=seed,
    )
    try:
        for row in trainer.train():
            if row["iteration"] % 5 == 0 or row["iteration"] == iterations:
                print(
                    f"{method:9s} iteration {row['iteration']:3d}  J = {row['J']:8.1f}  P(ice) = "
                    f"{row['psi_p0.1']:.2f}  return on ice {row['R_theta_0p1']:7.1f}, on the floor "
                    f"{row['R_theta_1']:7.1f}",
                    flush=True,
                )
    finally:
        trainer.shutdown()
    return trainer


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--rows", type=int, default=4, help="hoppers stepped together")
    p.add_argument("--batch-size", type=int, default=4000, help="steps per TRPO batch (whole episodes)")
    p.add_argument("--horizon", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--methods", nargs="+", default=["fpo_ucb_s", "naive"], choices=["fpo_ucb_s", "naive"])
    args = p.parse_args(argv)
    if min(args.iterations, args.rows, args.batch_size, args.horizon) < 1:
        p.error("--iterations, --rows, --batch-size and --horizon must be >= 1")
    results = {m: train(m, args.iterations, args.rows, args.batch_size, args.horizon, args.seed) for m in args.methods}
    print("\n| method | final J (last estimate) | return on ice | return on the floor |\n|---|---|---|---|")
    for m, trainer in results.items():
        last = trainer.history[-1]
        print(f"| {m} | {last['J']:.1f} | {last['R_theta_0p1']:.1f} | {last['R_theta_1']:.1f} |")
    return results


if __name__ == "__main__":
    main()
