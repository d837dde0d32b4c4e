"""Multi-dimensional θ: ProductVariable, its sampler, its J estimator (enumeration × tensor-product
G7–K15, or randomised QMC) and the schedules over the concatenated ψ."""

import math

import pytest
import torch
from scipy import integrate, stats
from tensordict import TensorDict
from torchrl.envs import TransformedEnv

from torchrl_fpo.bo.surrogates import FITBOSurrogate
from torchrl_fpo.evaluation import ExpectedReturn, ExpectedReturnResult, theta_from_tag, theta_tag
from torchrl_fpo.schedules import BOSchedule, RandomSchedule, ScheduleContext
from torchrl_fpo.transforms import SampleEnvVariable
from torchrl_fpo.variables import BetaVariable, ConstantVariable, DiscreteVariable, ProductVariable


def _zero_policy(td):
    return td.set("action", torch.zeros(*td.batch_size, 1))


@pytest.fixture
def mass_friction():
    return ProductVariable(
        [BetaVariable((2.0, 2.0)), DiscreteVariable([1.0, 0.2], [0.95, 0.05])], names=["mass", "friction"]
    )


def test_psi_is_the_concatenation(mass_friction):
    v = mass_friction
    assert (v.psi_dim, v.theta_dim, v.is_discrete, v.psi_is_box) == (3, 2, False, True)
    assert v.psi_names == ["psi_mass_alpha", "psi_mass_beta", "psi_friction_p0.2"]
    assert v.true_psi.tolist() == [2.0, 2.0, 0.05]
    assert v.psi_bounds.tolist() == [[0.1, 0.1, 0.0], [5.0, 5.0, 1.0]]
    with pytest.raises(ValueError, match=r"psi\[2:3\] \(part 'friction'\).*outside the bounds"):
        v.validate_psi([1.0, 1.0, 1.5])
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        v.validate_psi([1.0, 1.0])
    with pytest.raises(ValueError, match=r"part 'mass'"):
        v.validate_theta([[1.5, 1.0]])
    with pytest.raises(ValueError, match=r"part 'friction'.*values in"):
        v.validate_theta([[0.5, 0.3]])
    with pytest.raises(ValueError, match="last dimension of 2"):
        v.validate_theta([0.5, 1.0, 0.2])


def test_construction_errors():
    with pytest.raises(ValueError, match="at least two"):
        ProductVariable([BetaVariable()])
    with pytest.raises(ValueError, match=r"parts\[1\] must be an EnvVariable"):
        ProductVariable([BetaVariable(), 3.0])
    with pytest.raises(ValueError, match="one name per part"):
        ProductVariable([BetaVariable(), BetaVariable()], names=["a"])
    with pytest.raises(ValueError, match="distinct"):
        ProductVariable([BetaVariable(), BetaVariable()], names=["a", "a"])
    nested = ProductVariable(
        [ProductVariable([BetaVariable(), BetaVariable()], names=["a", "b"]), DiscreteVariable([0, 1], [0.9, 0.1])],
        names=["ab", "c"],
    )
    assert nested.names == ["ab_a", "ab_b", "c"] and nested.theta_dim == 3
    unnamed = ProductVariable([ProductVariable([BetaVariable(), BetaVariable()]), BetaVariable()])
    assert unnamed.names == ["theta0_theta0", "theta0_theta1", "theta1"]
    assert ProductVariable([BetaVariable(), BetaVariable()], names=(n for n in "ab")).names == ["a", "b"]


def test_densities_and_samples_are_the_parts(mass_friction):
    v = mass_friction
    theta = torch.tensor([[0.3, 1.0], [0.7, 0.2]], dtype=torch.float64)
    expected = [stats.beta(2, 2).logpdf(0.3) + math.log(0.95), stats.beta(2, 2).logpdf(0.7) + math.log(0.05)]
    assert v.prior.log_prob(theta).tolist() == pytest.approx(expected, abs=1e-12)
    psi = torch.tensor([0.5, 3.0, 0.5], dtype=torch.float64)
    q = v.proposal(psi).log_prob(theta)
    assert q.tolist() == pytest.approx(
        [stats.beta(0.5, 3).logpdf(0.3) + math.log(0.5), stats.beta(0.5, 3).logpdf(0.7) + math.log(0.5)], abs=1e-12
    )
    x = v.sample(psi, (20_000,), generator=torch.Generator().manual_seed(1))
    assert x.shape == (20_000, 2) and x.dtype == torch.float32
    assert float(x[:, 0].mean()) == pytest.approx(0.5 / 3.5, abs=0.01)
    assert float((x[:, 1] == torch.tensor(0.2)).float().mean()) == pytest.approx(0.5, abs=0.02)
    again = v.sample(psi, (20_000,), generator=torch.Generator().manual_seed(1))
    assert torch.equal(x, again)


def test_discrete_product_support_is_every_combination():
    v = ProductVariable([DiscreteVariable([0.0, 1.0], [0.9, 0.1]), DiscreteVariable([1.0, 0.2, 0.5], [0.5, 0.3, 0.2])])
    s = v.support
    assert v.is_discrete and s.values.shape == (6, 2)
    assert {tuple(r) for r in s.values.tolist()} == {(a, b) for a in (0.0, 1.0) for b in (1.0, 0.2, 0.5)}
    for row, p in zip(s.values.tolist(), s.probs.tolist()):
        assert p == pytest.approx({0.0: 0.9, 1.0: 0.1}[row[0]] * {1.0: 0.5, 0.2: 0.3, 0.5: 0.2}[row[1]])
    assert not v.psi_is_box  # the three-valued part's ψ lies on a simplex
    psi = RandomSchedule(v, seed=0).propose(None)
    assert psi.shape == (4,) and float(psi[1:].sum()) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="box"):
        BOSchedule(v)


def test_sampler_writes_theta_dim_entries(theta_return_env, mass_friction):
    env = TransformedEnv(theta_return_env(6, lambda t: t[:, :1], theta_dim=2), SampleEnvVariable(mass_friction, seed=3))
    td = env.reset()
    assert td["theta"].shape == (6, 2)
    env.transform.fix([0.25, 0.2])
    assert torch.equal(env.reset()["theta"], torch.tensor([[0.25, 0.2]] * 6))
    with pytest.raises(ValueError, match=r"shape \(6, 2\)"):
        env.transform.fix(torch.full((3, 2), 0.2))
    env.transform.unfix()
    env.transform.set_psi([1.0, 1.0, 1.0])
    assert (env.reset()["theta"][:, 1] == torch.tensor(0.2)).all()


def test_sampler_refuses_an_env_with_a_scalar_theta(theta_return_env, mass_friction):
    env = TransformedEnv(theta_return_env(2, lambda t: t, theta_dim=1), SampleEnvVariable(mass_friction))
    with pytest.raises(ValueError, match="2 entries"):
        env.reset()


def test_enumeration_over_a_discrete_product(theta_return_env):
    v = ProductVariable(
        [DiscreteVariable([0.0, 1.0], [0.9, 0.1]), DiscreteVariable([1.0, 3.0], [0.75, 0.25])], names=["a", "b"]
    )
    f = lambda t: (t[:, :1] + 1.0) * t[:, 1:]  # noqa: E731
    est = ExpectedReturn(lambda b: theta_return_env(b, f, theta_dim=2), v, max_steps=2, rollouts_per_node=2)
    res = est(_zero_policy)
    exact = sum(pa * pb * (a + 1) * b for a, pa in ((0, 0.9), (1, 0.1)) for b, pb in ((1, 0.75), (3, 0.25)))
    assert res.enumeration and res.value == pytest.approx(exact, abs=1e-5)
    diag = res.per_node("final_")
    assert diag["final_R_theta_1_3"] == pytest.approx(6.0) and diag["final_R_theta_0_1"] == pytest.approx(1.0)
    assert theta_from_tag(theta_tag(torch.tensor([1.0, 0.2]))) == (1.0, 0.2)


def test_tensor_product_rule_against_scipy(theta_return_env):
    """Beta(2, 2) × Beta(2, 1) × {0: 0.7, 2: 0.3}, R = exp(θ₁) · (1 + θ₂²) + θ₃: the tensor-product K15 value
    equals scipy's nested integration of the same integrand summed over the discrete part."""
    v = ProductVariable([BetaVariable((2.0, 2.0)), BetaVariable((2.0, 1.0)), DiscreteVariable([0.0, 2.0], [0.7, 0.3])])
    f = lambda t: torch.exp(t[:, :1]) * (1 + t[:, 1:2] ** 2) + t[:, 2:]  # noqa: E731
    est = ExpectedReturn(lambda b: theta_return_env(b, f, theta_dim=3), v, max_steps=2, rollouts_per_node=1)
    res = est(_zero_policy)
    p1, p2 = stats.beta(2, 2).pdf, stats.beta(2, 1).pdf
    smooth, _ = integrate.dblquad(lambda y, x: p1(x) * p2(y) * math.exp(x) * (1 + y * y), 0, 1, 0, 1)
    assert not res.enumeration and res.nodes.shape == (2 * 15 * 15, 3)
    assert res.value == pytest.approx(smooth + 0.3 * 2.0, abs=1e-5)
    assert res.error < 1e-4
    assert float((res.node_weights * res.node_returns).sum()) == pytest.approx(res.value, abs=1e-9)


def test_tensor_product_error_estimate_flags_a_rough_integrand(theta_return_env):
    v = ProductVariable([BetaVariable((1.0, 1.0)), BetaVariable((1.0, 1.0))])
    f = lambda t: (t[:, :1] + t[:, 1:] > 0.9).to(torch.float64)  # noqa: E731  (a kink: P = 1 − 0.9²/2)
    est = ExpectedReturn(lambda b: theta_return_env(b, f, theta_dim=2), v, max_steps=2, rollouts_per_node=1)
    res = est(_zero_policy)
    exact = 1 - 0.9**2 / 2
    assert abs(res.value - exact) > 1e-4  # not exact …
    assert res.error >= abs(res.value - exact) / 10  # … and the estimate says so, to the order of magnitude


def test_qmc_rule_and_its_confidence_interval(theta_return_env):
    """Four continuous parts (above the tensor-product limit): RQMC's estimate within its CI of the exact value,
    the CI shrinking with more points, and the same seed giving the same estimate."""
    v = ProductVariable([BetaVariable((2.0, 2.0))] * 2 + [BetaVariable((2.0, 1.0))] * 2)
    f = lambda t: t.sum(-1, keepdim=True) + t[:, :1] * t[:, 3:]  # noqa: E731
    exact = 0.5 + 0.5 + 2 / 3 + 2 / 3 + 0.5 * 2 / 3

    def estimate(points, seed=0):
        est = ExpectedReturn(
            lambda b: theta_return_env(b, f, theta_dim=4),
            v,
            max_steps=2,
            rollouts_per_node=1,
            qmc_points=points,
            seed=seed,
        )
        return est(_zero_policy)

    small, large = estimate(16), estimate(256)
    assert small.nodes.shape == (4 * 16, 4) and large.nodes.shape == (4 * 256, 4)
    assert abs(large.value - exact) <= large.error
    assert large.error < small.error
    assert estimate(64, seed=5).value == estimate(64, seed=5).value
    with pytest.raises(ValueError, match="power of 2"):
        ExpectedReturn(lambda b: None, v, max_steps=2, qmc_points=10)
    with pytest.raises(ValueError, match="qmc_replicates"):
        ExpectedReturn(lambda b: None, v, max_steps=2, qmc_replicates=1)
    with pytest.raises(ValueError, match="product_rule"):
        ExpectedReturn(lambda b: None, v, max_steps=2, product_rule="grid")


def test_qmc_interval_covers_the_rollouts_noise(noisy_theta_env):
    """A stochastic policy (action ~ N(μ, σ²)) on an env returning Σθ + action: over 40 estimate seeds the QMC
    interval covers the exact J = E[Σθ] + μ in most of them (each replicate has noise streams of its own; with
    the replicates sharing one noise draw it covered about one in eight)."""
    from torchrl_fpo.models import make_actor

    v = ProductVariable([BetaVariable((2.0, 2.0))] * 4)
    env = TransformedEnv(noisy_theta_env(2, lambda t: t.sum(-1, keepdim=True), theta_dim=4), SampleEnvVariable(v))
    torch.manual_seed(0)
    actor = make_actor(env, hidden=(4,), init_log_std=0.0)  # σ = 1
    with torch.no_grad():
        mu = float(actor.module[0](env.reset().select("observation"))["loc"][0, 0])
    exact = 4 * 0.5 + mu
    hits = 0
    for seed in range(40):
        est = ExpectedReturn(
            lambda b: noisy_theta_env(b, lambda t: t.sum(-1, keepdim=True), theta_dim=4),
            v,
            max_steps=2,
            rollouts_per_node=2,
            qmc_points=16,
            seed=seed,
        )
        res = est(actor)
        hits += abs(res.value - exact) <= res.error
    assert hits >= 30  # 95 % nominal; 30 of 40 leaves room for sampling


def test_qmc_by_hand_on_two_parts_matches_tensor_rule(theta_return_env):
    v = ProductVariable([BetaVariable((2.0, 2.0)), BetaVariable((3.0, 2.0))])
    f = lambda t: torch.cos(3 * t[:, :1]) + t[:, 1:] ** 3  # noqa: E731

    def make(rule):
        return ExpectedReturn(
            lambda b: theta_return_env(b, f, theta_dim=2),
            v,
            max_steps=2,
            rollouts_per_node=1,
            product_rule=rule,
            qmc_points=512,
        )

    tensor, qmc = make("tensor")(_zero_policy), make("qmc")(_zero_policy)
    assert tensor.error < 1e-6
    assert abs(qmc.value - tensor.value) <= max(qmc.error, 1e-3)


def _ctx(n, N, seed):
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(
        {
            "observation": 0.1 * n + 0.1 * torch.randn(3, 20, 1, generator=g),
            "action": torch.randn(3, 20, 1, generator=g),
            "mask": torch.ones(3, 20, dtype=torch.bool),
        },
        [3, 20],
    )
    return ScheduleContext(n, N, ExpectedReturnResult(0.0, 0.0, td, 60, torch.zeros(1), torch.zeros(1), torch.ones(1)))


def test_random_and_bo_schedules_over_the_concatenated_psi(mass_friction):
    r = RandomSchedule(mass_friction, seed=0)
    psis = torch.stack([r.propose(None) for _ in range(50)])
    lo, hi = mass_friction.psi_bounds
    assert ((psis >= lo) & (psis <= hi)).all() and psis.std(0).min() > 0.1
    bo = BOSchedule(mass_friction, seed=0, num_restarts=2, raw_samples=32, maxiter=20)
    for n in range(6):
        ctx = _ctx(n, 10, n)
        psi = bo.propose(ctx)
        mass_friction.validate_psi(psi)
        bo.observe(psi, ctx, float(psi[2] - 0.1 * psi[0]))
    assert torch.stack(bo.X).shape == (6, 3 + 1 + 2)  # [ψ (3), n/N, fingerprint]
    shared = FITBOSurrogate(num_samples=2, burn_in=2, warm_burn_in=1)
    a, b = BOSchedule(mass_friction, shared, seed=1), BOSchedule(mass_friction, shared, seed=2)
    assert a.surrogate is not b.surrogate and (a.surrogate.seed, b.surrogate.seed) == (1, 2)
    d = bo.diagnostics()
    assert {"gp_ls_psi_mass_alpha", "gp_ls_psi_friction_p0.2"} <= set(d)
    mass_friction.validate_psi(bo.propose(_ctx(6, 10, 6)))


def test_constant_part_has_no_psi():
    v = ProductVariable([ConstantVariable(1.0), BetaVariable()], names=["c", "b"])
    assert v.psi_dim == 2 and v.psi_names == ["psi_b_alpha", "psi_b_beta"]


def test_offer_on_a_product_uses_the_parts_scores_and_block_fisher(mass_friction):
    from torchrl_fpo.baselines.offer import fisher_information, score_function

    beta, disc = mass_friction.parts
    psi = torch.tensor([1.5, 2.5, 0.3], dtype=torch.float64)
    theta = torch.tensor([[0.2, 1.0], [0.6, 0.2], [0.2, 1.0]])
    score = score_function(mass_friction, psi, theta)
    assert torch.allclose(score[:, :2], score_function(beta, psi[:2], theta[:, 0]))
    assert torch.allclose(score[:, 2:], score_function(disc, psi[2:], theta[:, 1]))
    F = fisher_information(mass_friction, psi)
    assert torch.allclose(F[:2, :2], fisher_information(beta, psi[:2])) and F[2, 2] == pytest.approx(1 / (0.3 * 0.7))
    assert torch.count_nonzero(F[:2, 2]) == 0


def test_aloq_refuses_a_product(mass_friction):
    from torchrl_fpo.baselines.aloq import ALOQ

    with pytest.raises(ValueError, match="scalar θ"):
        ALOQ(mass_friction, dim=3)


def test_fpo_trains_on_a_product_theta(theta_return_env):
    """The whole loop on θ = (mass ~ Beta, friction ∈ {1, 0.2}): the critic reads both entries, J is the
    tensor-product estimate, ψ has three entries and the BO schedule moves them."""
    from torchrl_fpo.models import make_actor, make_critic
    from torchrl_fpo.objectives import TRPOLoss
    from torchrl_fpo.trainer import FPOTrainer

    var = ProductVariable([BetaVariable((2.0, 2.0)), DiscreteVariable([1.0, 0.2], [0.9, 0.1])], names=["m", "f"])
    f = lambda t: t[:, :1] * t[:, 1:]  # noqa: E731
    torch.manual_seed(0)
    env = TransformedEnv(theta_return_env(4, f, theta_dim=2, episode_len=3), SampleEnvVariable(var, seed=0))
    actor = make_actor(env, hidden=(8,))
    critic = make_critic(env, hidden=(8,))
    assert critic.module.net.mlp[0].in_features == 1 + 2
    ev = ExpectedReturn(
        lambda b: theta_return_env(b, f, theta_dim=2, episode_len=3), var, max_steps=3, rollouts_per_node=1
    )
    trainer = FPOTrainer(
        env=env,
        actor=actor,
        loss=TRPOLoss(actor, critic),
        evaluator=ev,
        iterations=3,
        batch_size=24,
        horizon=3,
        schedule=BOSchedule(var, seed=0, num_restarts=2, raw_samples=16, maxiter=10),
        progress=False,
        seed=0,
    )
    rows = list(trainer.train())
    trainer.shutdown()
    exact = 0.5 * (0.9 * 1.0 + 0.1 * 0.2)
    assert [r["J"] for r in rows] == pytest.approx([exact] * 3, abs=1e-5)  # the return does not depend on π
    psis = [(r["psi_m_alpha"], r["psi_m_beta"], r["psi_f_p0.2"]) for r in rows]
    assert len(set(psis)) == 3


@pytest.mark.parametrize("kind", ["serial", "parallel"])
def test_callback_adapter_sets_both_entries_per_row(kind):
    """Pendulum-v1 with θ = (mass offset, length) through SetThetaAtReset, on a SerialEnv and a ParallelEnv of
    two: one step with u = 1 moves each row's angular velocity by (3g/(2l)·sin θ + 3u/(m l²))·dt, which is
    checked against each row's own mass and length (so θ reached the simulator, in the workers too)."""
    from torchrl.envs import ParallelEnv, SerialEnv

    var = ProductVariable([BetaVariable((2.0, 2.0)), DiscreteVariable([1.0, 1.5], [0.8, 0.2])], names=["m", "l"])
    env = TransformedEnv(
        (SerialEnv if kind == "serial" else ParallelEnv)(2, _pendulum_mass_length), SampleEnvVariable(var, seed=0)
    )
    try:
        theta = torch.tensor([[0.25, 1.5], [0.75, 1.0]])
        env.transform.fix(theta)
        td = env.reset()
        td["action"] = torch.ones(2, 1)
        nxt = env.step(td)["next"]
        cos, sin, thdot = td["observation"].double().unbind(-1)
        m, length = 1.0 + theta[:, 0].double(), theta[:, 1].double()
        expected = (thdot + (3 * 10.0 / (2 * length) * sin + 3.0 / (m * length**2) * 1.0) * 0.05).clamp(-8, 8)
        assert torch.allclose(nxt["observation"][:, 2].double(), expected, atol=1e-5)
        other = (
            thdot + (3 * 10.0 / (2 * length.flip(0)) * sin + 3.0 / (m.flip(0) * length.flip(0) ** 2)) * 0.05
        ).clamp(-8, 8)
        assert not torch.allclose(nxt["observation"][:, 2].double(), other, atol=1e-3)  # the rows' θ differ
    finally:
        env.close()


def _set_mass_length(pendulum, theta):
    pendulum.m, pendulum.l = 1.0 + float(theta[0]), float(theta[1])


def _pendulum_mass_length():
    from torchrl.envs import GymEnv

    from torchrl_fpo.adapters import SetThetaAtReset

    return TransformedEnv(GymEnv("Pendulum-v1"), SetThetaAtReset(_set_mass_length, theta_dim=2))
