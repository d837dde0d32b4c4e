import math

import numpy as np
import pytest
import torch
from scipy import integrate

from torchrl_fpo.envs import CliffWalkerEnv
from torchrl_fpo.evaluation import ExpectedReturn, first_episode_mask
from torchrl_fpo.quadrature import kronrod_interval
from torchrl_fpo.variables import BetaVariable, DiscreteVariable


def _zero_policy(td):
    return td.set("action", torch.zeros(*td.batch_size, 1))


def test_interval_mapping(estimator, theta_return_env):
    x, kw, _ = kronrod_interval(0.2, 0.7)
    assert float((kw * torch.exp(x)).sum()) == pytest.approx(math.exp(0.7) - math.exp(0.2), rel=1e-14)


@pytest.fixture
def estimator(theta_return_env):
    """``make(f, variable, **kw)``: an ExpectedReturn over the fake env whose every return is ``f(θ)``."""

    def make(f, variable, **kw):
        return ExpectedReturn(lambda b: theta_return_env(b, f), variable, max_steps=3, **kw)

    return make


@pytest.mark.parametrize("degree", [0, 1, 7, 20])
def test_quadrature_is_exact_for_polynomials(degree, estimator):
    """p(θ) = 2θ and R(θ) = θ^d + 3: ∫ 2θ(θ^d + 3) = 2/(d+2) + 3, exact with one K15 interval."""
    var = BetaVariable((2.0, 1.0))
    est = estimator(lambda t: t**degree + 3.0, var, max_nodes=15)
    res = est(_zero_policy)
    assert res.value == pytest.approx(2 / (degree + 2) + 3.0, abs=2e-6)  # float32 rewards
    assert res.error < 1e-5 or degree == 20
    assert res.nodes.numel() == 15 and res.rollouts.shape[0] == 15 * 2
    assert res.num_steps == 30


def test_quadrature_error_shrinks_with_subdivision(estimator):
    var = BetaVariable((2.0, 1.0))
    f = lambda t: 1.0 / (t + 0.05) ** 2  # noqa: E731  (sharp near 0)
    exact = integrate.quad(lambda t: 2 * t / (t + 0.05) ** 2, 0, 1, epsabs=1e-12)[0]
    errs, ests = [], []
    for nodes in (15, 45, 105):
        res = estimator(f, var, max_nodes=nodes)(_zero_policy)
        errs.append(res.error)
        ests.append(abs(res.value - exact))
    assert errs[0] > errs[1] > errs[2]
    assert ests[0] > ests[2]
    assert ests[2] < 1e-3 * exact


def test_quadrature_stops_at_tol(estimator):
    var = BetaVariable((2.0, 1.0))
    res = estimator(lambda t: torch.sin(8 * t), var, max_nodes=105, tol=1e30)(_zero_policy)
    assert res.nodes.numel() == 15


def test_quadrature_under_another_prior(estimator):
    var = BetaVariable((0.5, 3.0), psi_low=0.1, psi_high=5.0)
    f = lambda t: torch.cos(3 * t)  # noqa: E731
    exact = integrate.quad(lambda t: np.cos(3 * t) * __import__("scipy").stats.beta(0.5, 3.0).pdf(t), 0, 1, limit=200)[
        0
    ]
    res = estimator(f, var, max_nodes=105)(_zero_policy)
    assert res.value == pytest.approx(exact, abs=2e-2)  # integrable singularity at 0


def test_enumeration_is_the_exact_sum(estimator):
    var = DiscreteVariable([2.0, 4.0], [0.98, 0.02])
    res = estimator(lambda t: t**2 + 1, var)(_zero_policy)
    assert res.value == pytest.approx(0.98 * 5 + 0.02 * 17, rel=1e-6)
    assert res.error == pytest.approx(0.0, abs=1e-9)
    assert res.rollouts.shape[0] == 2 * 5  # m = 5 per value, one batched rollout
    assert torch.allclose(res.node_weights, torch.tensor([0.98, 0.02], dtype=torch.float64))


def test_per_node_diagnostics_of_an_enumeration(estimator, length_velocity_env):
    var = DiscreteVariable([2.0, 4.0], [0.98, 0.02])
    res = estimator(lambda t: t**2 + 1, var)(_zero_policy)
    assert res.per_node() == {
        "R_theta_2": pytest.approx(5.0),
        "len_theta_2": 1.0,  # one-step episodes
        "R_theta_4": pytest.approx(17.0),
        "len_theta_4": 1.0,
    }
    # lengths and velocities from a direct count: θ = 2 runs 2 steps (v = 1, 2), θ = 5 runs 5 (v = 1..5)
    var = DiscreteVariable([2.0, 5.0], [0.5, 0.5])
    est = ExpectedReturn(lambda b: length_velocity_env(b), var, max_steps=6, rollouts_per_node=3)
    d = est(_zero_policy).per_node("final_")
    assert d == {
        "final_R_theta_2": 2.0,
        "final_len_theta_2": 2.0,
        "final_v_theta_2": pytest.approx(1.5),
        "final_R_theta_5": 5.0,
        "final_len_theta_5": 5.0,
        "final_v_theta_5": pytest.approx(3.0),
    }
    var = DiscreteVariable([-0.5, 1.0], [0.5, 0.5])
    assert set(estimator(lambda t: t, var)(_zero_policy).per_node()) == {
        "R_theta_m0p5",
        "len_theta_m0p5",
        "R_theta_1",
        "len_theta_1",
    }


def test_per_node_reports_only_what_the_env_declares(theta_return_env):
    from torchrl_fpo.protocols import PerThetaDiagnostic, per_theta_diagnostics

    base = type(theta_return_env(1, lambda t: t))

    class Undeclared(base):  # declares nothing
        pass

    assert per_theta_diagnostics(Undeclared.__new__(Undeclared)) == ()

    class Declares(base):
        per_theta_diagnostics = (PerThetaDiagnostic("v", "x_velocity", "step_mean"),)  # which its steps lack

    var = DiscreteVariable([2.0, 4.0], [0.5, 0.5])
    est = ExpectedReturn(lambda b: Declares(b, lambda t: t), var, max_steps=1, rollouts_per_node=2)
    with pytest.raises(ValueError, match="'v' of the step entry 'x_velocity'"):
        est(_zero_policy).per_node()
    for bad, match in (
        ((("v", "x", "step_mean"),), "tuple of PerThetaDiagnostic"),
        ((PerThetaDiagnostic("R", "x", "step_mean"),), "not R or len"),
    ):
        Declares.per_theta_diagnostics = bad
        with pytest.raises(ValueError, match=match):
            per_theta_diagnostics(Declares.__new__(Declares))
    with pytest.raises(ValueError, match="reduce must be one of"):
        PerThetaDiagnostic("v", "x_velocity", "median")
    with pytest.raises(ValueError, match="name must be an identifier"):
        PerThetaDiagnostic("v theta", "x_velocity", "step_mean")


def test_per_node_counts_rare_event_steps_per_episode():
    from torchrl_fpo.envs.mujoco import HalfCheetahSRE, MujocoTaskEnv
    from torchrl_fpo.models import make_actor

    task = HalfCheetahSRE(tolerance=100.0)  # every θ = 4 step is a bonus step
    est = ExpectedReturn(
        lambda b: MujocoTaskEnv(task, b, horizon=15, seed=0), task.variable(), max_steps=15, rollouts_per_node=2
    )
    res = est(make_actor(MujocoTaskEnv(task, 1, horizon=15), hidden=(4,)))
    d = res.per_node()
    assert d["events_theta_4"] == 15.0 and d["events_theta_2"] == 0.0
    est.close()


def test_per_node_is_empty_for_quadrature(estimator):
    res = estimator(lambda t: t, BetaVariable((2.0, 1.0)), max_nodes=15)(_zero_policy)
    assert res.per_node() == {}


def test_first_episode_mask():
    done = torch.tensor([[0, 1, 0, 1], [0, 0, 0, 1], [1, 0, 0, 0]], dtype=torch.bool)
    expected = torch.tensor([[1, 1, 0, 0], [1, 1, 1, 1], [1, 0, 0, 0]], dtype=torch.bool)
    assert torch.equal(first_episode_mask(done.unsqueeze(-1)), expected)


def test_common_random_numbers_on_the_cliff_walker():
    """Rollout j of every node sees the same noise: with no fall, the return is the same at every node."""
    var = BetaVariable()
    torch.manual_seed(0)
    from torchrl_fpo.models import make_actor

    env = CliffWalkerEnv(1)
    actor = make_actor(env)
    with torch.no_grad():  # a policy that drifts slowly left: never reaches the cliff
        actor.module[0].net[0][-1].bias.fill_(-0.5)
    est = ExpectedReturn(lambda b: CliffWalkerEnv(b, horizon=50), var, max_steps=50, rollouts_per_node=3, seed=0)
    td = est.rollout(actor, torch.tensor([[0.2] * 3, [0.6] * 3, [0.9] * 3]), seed=123)
    ret = (td["next", "reward"].squeeze(-1) * td["mask"]).sum(1).reshape(3, 3)
    assert torch.allclose(ret[0], ret[1]) and torch.allclose(ret[0], ret[2])
    assert not torch.allclose(ret[0, 0], ret[0, 1])
    # a second call draws a new seed: different numbers
    r1, r2 = est(actor), est(actor)
    assert r1.value != r2.value
    # the same seed reproduces
    est2 = ExpectedReturn(lambda b: CliffWalkerEnv(b, horizon=50), var, max_steps=50, rollouts_per_node=3, seed=0)
    assert est2(actor).value == r1.value


def test_cliff_walker_threshold_policy_reference():
    """The cliff walker: 'go right while s < 1' reaches J ≈ 475 (numpy simulation)."""

    def threshold(td):
        return td.set("action", torch.where(td["observation"] < 1.0, 1.0, -1.0))

    est = ExpectedReturn(lambda b: CliffWalkerEnv(b, seed=0), BetaVariable(), max_steps=500, rollouts_per_node=20)
    res = est(threshold)
    assert res.value == pytest.approx(475, abs=12)


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(max_steps=0), "max_steps"),
        (dict(rollouts_per_node=0), "rollouts_per_node"),
        (dict(tol=-1.0), "tol"),
        (dict(max_nodes=30), "max_nodes"),
    ],
)
def test_bad_arguments(kw, match, theta_return_env):
    kw = {"max_steps": 5, **kw}
    with pytest.raises(ValueError, match=match):
        ExpectedReturn(lambda b: theta_return_env(b, lambda t: t), BetaVariable(), **kw)


def test_wrong_batch_size_env_is_reported(theta_return_env):
    est = ExpectedReturn(lambda b: theta_return_env(1, lambda t: t), BetaVariable(), max_steps=2)
    with pytest.raises(ValueError, match="batch size"):
        est(_zero_policy)


def test_quadrature_rounds_share_the_env_noise():
    """The 15-node round and a bisection round of one estimate replay the same per-step noise for each
    rollout index: with a policy that never moves, every rollout j sees s_t = s_0 + its noise, whatever round."""
    import torch
    from tensordict.nn import TensorDictModule

    from torchrl_fpo.envs import CliffWalkerEnv
    from torchrl_fpo.variables import BetaVariable

    still = TensorDictModule(lambda obs: torch.zeros_like(obs), in_keys=["observation"], out_keys=["action"])
    est = ExpectedReturn(
        lambda b: CliffWalkerEnv(b),
        BetaVariable((2.0, 1.0)),
        max_steps=30,
        rollouts_per_node=2,
        max_nodes=45,
        deterministic=True,
        allow_truncation=True,
    )
    theta = torch.full((15, 2), 0.9)
    a = est.rollout(still, theta, seed=11)
    b = est.rollout(still, torch.full((30, 2), 0.9), seed=11)
    for j in (0, 1):
        assert torch.equal(a["observation"][j], b["observation"][j])  # step by step, across batch sizes
        assert torch.equal(a["observation"][j::2], a["observation"][j].expand(15, -1, -1))


def test_max_steps_below_the_horizon_is_an_error_unless_allowed():
    from torchrl_fpo.envs import CliffWalkerEnv
    from torchrl_fpo.models import make_actor
    from torchrl_fpo.variables import BetaVariable

    var = BetaVariable((2.0, 1.0))
    actor = make_actor(CliffWalkerEnv(1))
    short = ExpectedReturn(lambda b: CliffWalkerEnv(b, horizon=50), var, max_steps=20, max_nodes=15)
    with pytest.raises(ValueError, match="max_steps=20 ended 30 of 30 episodes before they were done"):
        short(actor)
    ok = ExpectedReturn(lambda b: CliffWalkerEnv(b, horizon=50), var, max_steps=20, max_nodes=15, allow_truncation=True)
    assert ok(actor).rollouts.shape == (30, 20)


def test_rows_whose_episode_ended_are_not_stepped(theta_length_env):
    """In a SerialEnv of one-row envs whose episodes last 1 + θ steps, each row is stepped exactly that often."""
    from functools import partial

    from torchrl.envs import SerialEnv

    log: list[int] = []
    var = DiscreteVariable([0.0, 3.0], [0.5, 0.5])
    est = ExpectedReturn(lambda b: SerialEnv(b, partial(theta_length_env, log)), var, max_steps=4, rollouts_per_node=2)
    res = est(_zero_policy)
    assert res.value == pytest.approx(0.5 * 0.0 + 0.5 * 3.0)
    assert sorted(log).count(0) == 2 * 1 and sorted(log).count(3) == 2 * 4  # no step after an episode's end
    est.close()


def test_a_policy_for_other_observations_is_named(theta_return_env):
    """A policy built for 3 observation features on an env with 1: a ValueError naming the observation's shape,
    not a bare matrix-multiplication error."""
    from tensordict.nn import TensorDictModule

    policy = TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["action"])
    est = ExpectedReturn(lambda b: theta_return_env(b, lambda t: t), BetaVariable(), max_steps=3, max_nodes=15)
    with pytest.raises(
        ValueError,
        match=r"cannot act on the evaluation env's observations .*'observation': \(30, 1\)"
        r".*in_keys \['observation'\]",
    ):
        est(policy)
