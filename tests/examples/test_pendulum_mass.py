"""The Pendulum example at a tiny budget: ψ moves under FPO, and each row's pendulum has its own mass."""

import pendulum_mass


def test_fpo_moves_psi_and_each_row_gets_its_mass():
    trainer = pendulum_mass.train("fpo_ucb_s", iterations=2, rows=2, batch_size=400, max_nodes=15, seed=0)
    psis = [(r["psi_alpha"], r["psi_beta"]) for r in trainer.history]
    assert len(psis) == 2 and psis[0] != psis[1]  # ψ_0 a seeded draw, ψ_1 the BO proposal
    assert all(r["J"] == r["J"] for r in trainer.history)  # estimated every iteration
    env = trainer.env
    env.reset()  # rows drawn from the last ψ; each pendulum's mass follows its own θ
    theta = env.transform.theta.flatten()
    masses = [e.transform.simulator().m for e in env.base_env._envs]
    assert theta[0] != theta[1]
    assert masses == [1.0 + 2.0 * float(t) for t in theta]
    env.close()
