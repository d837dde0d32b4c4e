"""The Hopper example at a tiny budget: ψ = P(ice) moves under FPO, and each row's floor has its θ's friction."""

import hopper_friction
import pytest


def test_fpo_moves_psi_and_each_row_gets_its_floor():
    trainer = hopper_friction.train("fpo_ucb_s", iterations=2, rows=2, batch_size=80, horizon=40, seed=0)
    psis = [r["psi_p0.1"] for r in trainer.history]
    assert len(psis) == 2 and psis[0] != psis[1]
    assert all(r["R_theta_0p1"] == r["R_theta_0p1"] and r["R_theta_1"] == r["R_theta_1"] for r in trainer.history)
    env = trainer.env
    env.transform.fix(__import__("torch").tensor([[0.1], [1.0]]))  # one icy row, one nominal
    env.reset()
    frictions = [float(e.transform[0].simulator().model.geom("floor").friction[0]) for e in env.base_env._envs]
    assert frictions == pytest.approx([0.1 * frictions[1], frictions[1]])
    env.close()
