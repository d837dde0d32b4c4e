import pytest
import torch
from torchrl.envs import TransformedEnv

from torchrl_fpo.baselines import ALOQ, ALOQTrainer
from torchrl_fpo.baselines.aloq import quadrature_rule
from torchrl_fpo.evaluation import ExpectedReturn
from torchrl_fpo.models import make_actor
from torchrl_fpo.transforms import SampleEnvVariable
from torchrl_fpo.variables import BetaVariable, DiscreteVariable


def _fitted(dim=2, n=30, seed=0):
    var = BetaVariable((2.0, 1.0))
    g = torch.Generator().manual_seed(seed)
    aloq = ALOQ(var, dim, bound=1.0, init_points=1, seed=seed)
    for _ in range(n):
        x = torch.rand(dim, generator=g, dtype=torch.float64) * 2 - 1
        theta = float(torch.rand(1, generator=g))
        aloq.observe(x, theta, float(torch.sin(3 * x).sum() + 2 * theta**2 + 0.05 * torch.randn(1, generator=g)))
    aloq.fit()
    return aloq, var


def test_the_quadrature_rule_integrates_under_p():
    var = BetaVariable((2.0, 1.0))  # density 2θ on [0, 1]
    nodes, w = quadrature_rule(var, 10)
    assert w.sum().item() == pytest.approx(1.0)
    assert (w * nodes).sum().item() == pytest.approx(2 / 3, abs=1e-6)  # E[θ]
    assert (w * nodes**2).sum().item() == pytest.approx(1 / 2, abs=1e-6)  # E[θ²]
    nodes, w = quadrature_rule(DiscreteVariable([0.0, 1.0], [0.95, 0.05]))
    assert nodes.tolist() == [0.0, 1.0] and w.tolist() == pytest.approx([0.95, 0.05])


def test_the_marginal_matches_monte_carlo_over_theta_from_the_same_gp():
    aloq, var = _fitted()
    x = torch.tensor([[0.3, -0.5], [-0.9, 0.8]], dtype=torch.float64)
    mean, variance = aloq.marginal(x)
    g = torch.Generator().manual_seed(1)
    thetas = var.sample(var.true_psi, (3000,), generator=g).reshape(-1).to(torch.float64)
    for i in range(2):
        pts = torch.cat([aloq._x_unit(x[i]).expand(3000, 2), aloq._theta_unit(thetas).unsqueeze(-1)], -1)
        with torch.no_grad():
            post = aloq.model.posterior(pts)
        mc_mean = post.mean.mean()  # E_θ[μ(x, θ)]
        mc_var = post.mvn.covariance_matrix.mean()  # E_{θ,θ'}[k_post((x, θ), (x, θ'))] = Var(E_θ f)
        assert mean[i].item() == pytest.approx(mc_mean.item(), abs=0.03 * post.mean.std().item() + 1e-3)
        assert variance[i].item() == pytest.approx(mc_var.item(), rel=0.05)


def _fantasy_reductions(aloq, x_unit):
    """Brute force: for every θ candidate, the marginal's posterior variance at x minus its variance after
    conditioning the GP (its hyperparameters fixed) on one more, noisy observation at (x, θ)."""
    J, d = aloq.nodes.numel(), x_unit.numel()
    pts = torch.cat([x_unit.expand(J, d), aloq._theta_unit(aloq.nodes).unsqueeze(-1)], -1)
    with torch.no_grad():
        before = float(aloq.weights @ aloq.model.posterior(pts).mvn.covariance_matrix @ aloq.weights)
        out = []
        for t in aloq.theta_candidates:
            pt = torch.cat([x_unit, aloq._theta_unit(t).reshape(1)]).reshape(1, 1, -1)
            fantasy = aloq.model.condition_on_observations(pt, torch.zeros(1, 1, 1, dtype=torch.float64))
            out.append(before - float(aloq.weights @ fantasy.posterior(pts).mvn.covariance_matrix @ aloq.weights))
    return torch.tensor(out)


@pytest.mark.parametrize("scale", [1.0, 1000.0])
def test_theta_is_the_fantasy_maximiser_of_the_variance_reduction(scale):
    """On random policies, the chosen θ is the candidate whose fantasy observation most reduces the marginal's
    variance, for returns of order 1 and of order 1000 (where mixing standardised and return units misranks)."""
    var = BetaVariable((2.0, 1.0))
    g = torch.Generator().manual_seed(3)
    aloq = ALOQ(var, 3, bound=1.0, init_points=1, theta_grid=41, seed=0)
    for _ in range(25):
        x = torch.rand(3, generator=g, dtype=torch.float64) * 2 - 1
        theta = float(torch.rand(1, generator=g))
        y = torch.sin(3 * x).sum() + 4 * theta**2 + 0.3 * torch.randn(1, generator=g, dtype=torch.float64)
        aloq.observe(x, theta, float(scale * y))
    aloq.fit()
    for _ in range(12):
        x_unit = torch.rand(3, generator=g, dtype=torch.float64)
        reductions = _fantasy_reductions(aloq, x_unit)
        chosen = aloq._best_theta(x_unit)
        at_chosen = reductions[int(torch.argmin((aloq.theta_candidates - chosen).abs()))]
        assert at_chosen >= reductions.max() * (1 - 1e-6), (chosen, float(at_chosen), float(reductions.max()))


def test_aloq_improves_a_toy_policy_within_a_small_budget(quadratic_theta_env):
    torch.manual_seed(0)
    var = BetaVariable((2.0, 1.0))
    env = TransformedEnv(quadratic_theta_env(1), SampleEnvVariable(var, seed=0))
    actor = make_actor(env, hidden=(), init_log_std=-3.0)  # a = w·1 + b (+ small noise)
    actor.module[0].net[1].state_independent_scale.requires_grad_(False)  # two searched parameters: w and b
    ev = ExpectedReturn(quadratic_theta_env, var, max_steps=1, rollouts_per_node=4, max_nodes=15, seed=3)
    rollouts = ExpectedReturn(quadratic_theta_env, var, max_steps=1, rollouts_per_node=1, seed=4)
    aloq = ALOQ(var, 2, bound=2.0, init_points=5, num_restarts=2, raw_samples=64, seed=0)
    tr = ALOQTrainer(
        actor=actor,
        variable=var,
        rollouts=rollouts,
        evaluator=ev,
        iterations=25,
        eval_every=5,
        aloq=aloq,
        progress=False,
    )
    rows = tr.train()
    tr.shutdown()
    design_best = max(r["J"] for r in rows[:5] if r["J"] == r["J"])  # after the Sobol design
    assert rows[-1]["J"] > design_best
    assert rows[-1]["J"] > -0.1  # the optimum is −Var(θ) = −1/18 ≈ −0.056
    w, b = (p.item() for p in actor.parameters() if p.requires_grad)
    assert w + b == pytest.approx(2 / 3, abs=0.2)  # the action near E[θ]


def test_state_round_trips_and_bad_arguments_are_named():
    aloq, var = _fitted(n=5)
    fresh = ALOQ(var, 2, bound=1.0, init_points=1, seed=0)
    fresh.load_state_dict(aloq.state_dict())
    assert torch.equal(fresh.X, aloq.X) and torch.equal(fresh.Y, aloq.Y)
    with pytest.raises(ValueError, match="2 entries, this ALOQ 3"):
        ALOQ(var, 3).load_state_dict(aloq.state_dict())
    with pytest.raises(ValueError, match="bound must be"):
        ALOQ(var, 2, bound=0)
    with pytest.raises(ValueError, match="init_points must be"):
        ALOQ(var, 2, init_points=0)
