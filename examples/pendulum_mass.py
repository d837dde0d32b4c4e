"""Your own simulator: gymnasium's Pendulum-v1 with θ setting the pendulum's mass, FPO-UCB(S) against Naive.

    python examples/pendulum_mass.py --iterations 20

θ ~ Beta(1.5, 5) on [0, 1] sets the mass to 1 + 2θ: mostly light pendulums and,
rarely, ones up to three times as heavy. Everything here is the library's parts on
an ordinary TorchRL ``GymEnv``: the θ adapter on each row, the sampler on the
``SerialEnv``, the TRPO loss, J by adaptive Gauss–Kronrod over θ, and the ψ
schedule (BO on the policy's state fingerprint, or θ ~ p(θ)). Prints J per
iteration and the final table.
"""

from __future__ import annotations

import argparse

import torch
from torchrl.envs import GymEnv, SerialEnv, TransformedEnv

from torchrl_fpo import BetaVariable, SampleEnvVariable
from torchrl_fpo.adapters import SetThetaAtReset
from torchrl_fpo.evaluation import ExpectedReturn
from torchrl_fpo.models import make_actor, make_critic
from torchrl_fpo.objectives import TRPOLoss
from torchrl_fpo.schedules import BOSchedule, NaiveSchedule
from torchrl_fpo.trainer import FPOTrainer

HORIZON = 200  # Pendulum-v1's time limit


def set_mass(pendulum, theta):
    """θ of this row → the gymnasium env's mass."""
    pendulum.m = 1.0 + 2.0 * float(theta)


def make_pendulum():
    return TransformedEnv(GymEnv("Pendulum-v1"), SetThetaAtReset(set_mass))


def train(method: str, iterations: int, rows: int, batch_size: int, max_nodes: int, seed: int) -> FPOTrainer:
    """Trains one policy; returns the trainer (its ``history`` holds the metrics rows, ``sampler`` the θ buffer)."""
    torch.manual_seed(seed)
    variable = BetaVariable((1.5, 5.0))
    env = TransformedEnv(SerialEnv(rows, make_pendulum), SampleEnvVariable(variable, seed=seed))
    env.set_seed(seed)
    actor = make_actor(env, hidden=(32, 32), activation="tanh")
    loss = TRPOLoss(actor, make_critic(env), max_kl=0.01)
    evaluator = ExpectedReturn(
        lambda b: SerialEnv(b, make_pendulum),
        variable,
        max_steps=HORIZON,
        rollouts_per_node=1,
        max_nodes=max_nodes,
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
        horizon=HORIZON,
        progress=False,
        seed=seed,
    )
    try:
        for row in trainer.train():
            if row["iteration"] % 5 == 0 or row["iteration"] == iterations:
                print(
                    f"{method:9s} iteration {row['iteration']:3d}  J = {row['J']:9.1f}  "
                    f"psi = ({row['psi_alpha']:.2f}, {row['psi_beta']:.2f})",
                    flush=True,
                )
    finally:
        trainer.shutdown()
    return trainer


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--rows", type=int, default=8, help="pendulums stepped together")
    p.add_argument("--batch-size", type=int, default=3200, help="steps per TRPO batch (whole episodes)")
    p.add_argument("--max-nodes", type=int, default=15, help="Gauss–Kronrod nodes per J estimate (15 + 30·k)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--methods", nargs="+", default=["fpo_ucb_s", "naive"], choices=["fpo_ucb_s", "naive"])
    args = p.parse_args(argv)
    if args.iterations < 1 or args.rows < 1 or args.batch_size < 1:
        p.error("--iterations, --rows and --batch-size must be >= 1")
    results = {
        m: train(m, args.iterations, args.rows, args.batch_size, args.max_nodes, args.seed) for m in args.methods
    }
    print("\n| method | final J (last estimate) |\n|---|---|")
    for m, trainer in results.items():
        print(f"| {m} | {trainer.history[-1]['J']:.1f} |")
    return results


if __name__ == "__main__":
    main()
