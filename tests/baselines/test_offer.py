import pytest
import torch
from torchrl.envs import TransformedEnv

from torchrl_fpo.baselines import OFFER, second_moment_step
from torchrl_fpo.evaluation import ExpectedReturn
from torchrl_fpo.models import make_actor, make_critic
from torchrl_fpo.objectives import TRPOLoss
from torchrl_fpo.trainer import FPOTrainer
from torchrl_fpo.transforms import SampleEnvVariable
from torchrl_fpo.variables import BetaVariable, DiscreteVariable


def _binary(p_rare=0.05):
    return DiscreteVariable([0.0, 1.0], [1 - p_rare, p_rare], rare_index=1)


def _true_second_moment(q, p1, g0, g1):
    """M(q) = E_q[w² ‖g‖²] for a binary θ whose episodes have gradient norms g0 (θ = 0) and g1 (θ = 1)."""
    p0 = 1 - p1
    return p0**2 * g0**2 / (1 - q) + p1**2 * g1**2 / q


@pytest.mark.parametrize("q0", [0.05, 0.2, 0.6, 0.95])
def test_the_step_decreases_the_second_moment_and_reaches_its_known_optimum(q0):
    p1, g0, g1 = 0.05, 1.0, 40.0  # the rare θ's gradients are 40 times larger
    q_star = p1 * g1 / ((1 - p1) * g0 + p1 * g1)  # argmin M: q ∝ p·‖g‖
    var = _binary(p1)
    gen = torch.Generator().manual_seed(0)
    psi = torch.tensor([q0], dtype=torch.float64)
    for k in range(60):
        theta = var.sample(psi, (5_000,), generator=gen).reshape(-1)
        sq = torch.where(theta == 1.0, g1**2, g0**2)
        new, m_hat, _ = second_moment_step(var, psi, theta, sq, beta=0.1, margin=0.01)
        if k == 0:  # the first step, from every side of the optimum, lowers the true second moment
            assert _true_second_moment(new.item(), p1, g0, g1) < _true_second_moment(q0, p1, g0, g1)
            assert m_hat == pytest.approx(_true_second_moment(q0, p1, g0, g1), rel=0.1)  # M̂ estimates M
        psi = new
    assert psi.item() == pytest.approx(q_star, abs=0.03)


def test_the_score_is_the_analytic_gradient_of_log_q():
    from torchrl_fpo.baselines.offer import score_function

    var = BetaVariable((2.0, 1.0))
    psi = torch.tensor([1.5, 3.0], dtype=torch.float64)
    theta = torch.tensor([0.1, 0.5, 0.9], dtype=torch.float64)
    a, b = psi
    dg = torch.special.digamma
    expected = torch.stack([torch.log(theta) - dg(a) + dg(a + b), torch.log1p(-theta) - dg(b) + dg(a + b)], -1)
    assert torch.allclose(score_function(var, psi, theta), expected, atol=1e-10)
    var = _binary(0.05)
    s = score_function(var, torch.tensor([0.2], dtype=torch.float64), torch.tensor([0.0, 1.0]))
    assert torch.allclose(s.flatten(), torch.tensor([-1 / 0.8, 1 / 0.2], dtype=torch.float64))


def test_fisher_information_is_the_known_one():
    from torchrl_fpo.baselines.offer import fisher_information

    F = fisher_information(_binary(0.05), torch.tensor([0.2], dtype=torch.float64))
    assert F.item() == pytest.approx(1 / (0.2 * 0.8))  # Bernoulli: 1 / (q (1 - q))
    a, b = 1.5, 3.0
    F = fisher_information(BetaVariable((2.0, 1.0)), torch.tensor([a, b], dtype=torch.float64))
    tg = lambda x: torch.special.polygamma(1, torch.tensor(x, dtype=torch.float64)).item()  # noqa: E731
    expected = torch.tensor([[tg(a) - tg(a + b), -tg(a + b)], [-tg(a + b), tg(b) - tg(a + b)]], dtype=torch.float64)
    assert torch.allclose(F, expected, atol=1e-8)


def test_projection_keeps_psi_inside_the_shrunk_bounds():
    var = _binary(0.05)
    theta = torch.ones(10)  # only rare episodes with large gradients: a push towards q = 1
    new, _, _ = second_moment_step(
        var, torch.tensor([0.98], dtype=torch.float64), theta, torch.full((10,), 1e6), beta=10.0, margin=0.01
    )
    assert new.item() == pytest.approx(0.99)


def test_weights_are_p_over_q_on_an_env_with_known_theta(theta_return_env):
    torch.manual_seed(0)
    var = _binary(0.1)
    base = theta_return_env(8, lambda th: 1.0 + 10.0 * th, episode_len=3)
    env = TransformedEnv(base, SampleEnvVariable(var, psi=[0.1], seed=0))
    actor = make_actor(env, hidden=(4,))
    loss = TRPOLoss(actor, make_critic(env, hidden=(4,)))
    ev = ExpectedReturn(
        lambda b: theta_return_env(b, lambda th: 1.0 + 10.0 * th, episode_len=3),
        var,
        max_steps=3,
        rollouts_per_node=2,
        seed=1,
    )
    offer = OFFER(var, beta=0.05, psi0=[0.5])
    tr = FPOTrainer(
        env=env,
        actor=actor,
        loss=loss,
        schedule=offer,
        evaluator=ev,
        iterations=1,
        batch_size=48,
        horizon=3,
        progress=False,
    )
    assert tr.processor is offer  # the schedule serves as the processor
    seen = []
    step = loss.actor_step
    loss.actor_step = lambda td: seen.append(td.clone()) or step(td)
    row = tr.step()
    tr.shutdown()
    batch = seen[0]
    theta, w = batch["theta"].flatten(), batch["weight"].flatten()
    assert set(theta.tolist()) == {0.0, 1.0}
    assert torch.allclose(w[theta == 1.0], torch.tensor(0.1 / 0.5)) and torch.allclose(
        w[theta == 0.0], torch.tensor(0.9 / 0.5)
    )
    assert row["psi_p1"] == 0.5 and offer.psi.item() != 0.5  # ψ moved after the batch
    assert set(offer.state_dict()) == {"psi"}
    fresh = OFFER(var)
    fresh.load_state_dict(offer.state_dict())
    assert torch.equal(fresh.psi, offer.psi)


def test_bad_arguments_are_named():
    var = _binary()
    with pytest.raises(ValueError, match="beta must be"):
        OFFER(var, beta=0)
    with pytest.raises(ValueError, match="margin must be"):
        OFFER(var, margin=0.5)
    with pytest.raises(ValueError, match="two values"):
        OFFER(DiscreteVariable([0.0, 1.0, 2.0], [0.5, 0.3, 0.2]))
    with pytest.raises(ValueError, match="psi0"):
        OFFER(var, psi0=[0.0])
    with pytest.raises(RuntimeError, match="bind"):
        OFFER(var).process(None, None)
