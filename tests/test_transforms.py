"""SampleEnvVariable, tested as TorchRL tests its transforms: single, serial and parallel envs, Compose."""

from functools import partial

import pytest
import torch
from scipy import stats
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import Compose, ParallelEnv, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_fpo.envs import CliffWalkerEnv, make_env
from torchrl_fpo.transforms import SampleEnvVariable
from torchrl_fpo.variables import BetaVariable, DiscreteVariable


def _single(b=4):
    return CliffWalkerEnv(b, seed=0)


def _serial(b=4):
    return SerialEnv(b, partial(CliffWalkerEnv, 1, seed=0))


def _parallel(b=4):
    return ParallelEnv(b, partial(CliffWalkerEnv, 1, seed=0), mp_start_method="fork")


MAKERS = {"single": _single, "serial": _serial, "parallel": _parallel}


@pytest.mark.parametrize("kind", list(MAKERS))
def test_check_env_specs(kind):
    env = TransformedEnv(MAKERS[kind](), SampleEnvVariable(BetaVariable(), seed=0))
    try:
        check_env_specs(env)
    finally:
        env.close()


@pytest.mark.parametrize("kind", list(MAKERS))
def test_theta_reaches_the_base_env_and_every_step(kind):
    env = TransformedEnv(MAKERS[kind](), SampleEnvVariable(BetaVariable(), psi=[0.5, 0.5], seed=1))
    try:
        td = env.rollout(5, break_when_any_done=False)
        theta0 = env.transform.theta
        # the same θ per row at every step, as drawn by the sampler (so the base env used it)
        first = td[..., 0]["theta"]  # time is the last batch dim
        assert torch.equal(first, theta0)
        assert (td["theta"] == first.unsqueeze(-2)).all()
        assert (td["next", "theta"] == td["theta"]).all()
        assert theta0.flatten().unique().numel() == theta0.numel()  # rows differ
    finally:
        env.close()


def test_inside_compose():
    env = TransformedEnv(_single(), Compose(StepCounter(max_steps=10), SampleEnvVariable(BetaVariable(), seed=0)))
    check_env_specs(env)
    td = env.rollout(12, break_when_any_done=False)
    assert (td["theta"][:, :10] == td["theta"][:, :1]).all()


def test_an_env_that_ignores_theta_is_an_error_unless_allowed(no_theta_env):
    """An env that does not list θ in its state spec would never see it: an error at the first reset; with
    allow_unconsumed=True (θ for the critic only) it still gets θ in its outputs from the transform."""
    NoTheta = no_theta_env

    with pytest.raises(ValueError, match="does not list 'theta' in its state spec, so the θ drawn here would never"):
        TransformedEnv(NoTheta(3), SampleEnvVariable(BetaVariable(), seed=0)).reset()
    serial = SerialEnv(2, partial(NoTheta, 3))
    with pytest.raises(ValueError, match="base env SerialEnv does not list 'theta'"):
        TransformedEnv(serial, SampleEnvVariable(BetaVariable(), seed=0)).reset()
    env = TransformedEnv(NoTheta(3), SampleEnvVariable(BetaVariable(), seed=0, allow_unconsumed=True))
    check_env_specs(env)
    td = env.rollout(3)
    assert (td["next", "theta"] == env.transform.theta.unsqueeze(1)).all()


@pytest.mark.parametrize("kind", ["single", "serial", "parallel"])
def test_partial_reset_redraws_only_reset_rows(kind):
    env = TransformedEnv(MAKERS[kind](), SampleEnvVariable(BetaVariable(), seed=3))
    try:
        td = env.reset()
        before = env.transform.theta.reshape(4)
        shape = env.full_done_spec["done"].shape
        reset = torch.tensor([True, False, True, False]).reshape(shape)
        td = env.reset(TensorDict({"_reset": reset}, env.batch_size))
        after = env.transform.theta.reshape(4)
        assert torch.equal(after[[1, 3]], before[[1, 3]])
        assert (after[[0, 2]] != before[[0, 2]]).all()
        # for rows not being reset TorchRL returns the caller's input; the reset rows carry the new θ
        assert torch.equal(td["theta"].reshape(4)[[0, 2]], after[[0, 2]])
    finally:
        env.close()


def test_theta_constant_within_episodes_through_collector_auto_resets():
    # a policy that always walks right: episodes end by falling after ~40-80 steps
    env = TransformedEnv(CliffWalkerEnv(4, seed=0, horizon=500), SampleEnvVariable(BetaVariable(), seed=0))
    policy = lambda td: td.set("action", torch.ones(*td.batch_size, 1))  # noqa: E731
    col = Collector(env, policy, frames_per_batch=4 * 300, total_frames=4 * 300, auto_register_policy_transforms=False)
    batch = next(iter(col))
    col.shutdown()
    done = batch["next", "done"].squeeze(-1)
    theta = batch["theta"].squeeze(-1)
    episodes = 0
    for row in range(4):
        ends = done[row].nonzero().flatten().tolist()
        start = 0
        values = []
        for end in ends:
            seg = theta[row, start : end + 1]
            assert (seg == seg[0]).all(), "θ changed inside an episode"
            values.append(seg[0].item())
            start = end + 1
            episodes += 1
        assert len(set(values)) == len(values), "a new episode must draw a new θ"
    assert episodes >= 8


def test_empirical_distribution_matches_q_psi():
    psi = [0.7, 2.5]
    env = TransformedEnv(CliffWalkerEnv(4000, seed=0), SampleEnvVariable(BetaVariable(), psi=psi, seed=11))
    draws = torch.cat([env.reset()["theta"].flatten() for _ in range(3)]).numpy()
    assert stats.kstest(draws, stats.beta(*psi).cdf).pvalue > 0.01
    # and the test has power: the prior is rejected
    assert stats.kstest(draws, stats.beta(2.0, 1.0).cdf).pvalue < 1e-6


def test_discrete_empirical_frequency(theta_return_env):
    var = DiscreteVariable([0.0, 1.0], [0.95, 0.05])
    env = TransformedEnv(theta_return_env(5000, lambda t: t), SampleEnvVariable(var, psi=[0.4], seed=0))
    theta = env.reset()["theta"]
    assert abs((theta == 1.0).double().mean().item() - 0.4) < 4 * (0.24 / 5000) ** 0.5


def test_new_psi_takes_effect_at_next_reset():
    env = TransformedEnv(CliffWalkerEnv(2000, seed=0), SampleEnvVariable(BetaVariable(), psi=[5.0, 0.1], seed=0))
    td = env.reset()
    assert td["theta"].mean() > 0.9
    env.transform.set_psi([0.1, 5.0])
    td = env.rand_step(td)
    assert td["next", "theta"].mean() > 0.9  # unchanged inside the episode
    td = env.reset()
    assert td["theta"].mean() < 0.1
    assert torch.allclose(env.transform.psi, torch.tensor([0.1, 5.0], dtype=torch.float64))


def test_same_seed_same_draws():
    a = TransformedEnv(CliffWalkerEnv(10), SampleEnvVariable(BetaVariable(), seed=5)).reset()["theta"]
    b = TransformedEnv(CliffWalkerEnv(10), SampleEnvVariable(BetaVariable(), seed=5)).reset()["theta"]
    c = TransformedEnv(CliffWalkerEnv(10), SampleEnvVariable(BetaVariable(), seed=6)).reset()["theta"]
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_fix_and_unfix():
    env = TransformedEnv(CliffWalkerEnv(3, seed=0), SampleEnvVariable(BetaVariable(), seed=0))
    env.transform.fix(0.25)
    assert (env.reset()["theta"] == 0.25).all()
    env.transform.fix(torch.tensor([0.1, 0.2, 0.3]))
    assert torch.allclose(env.reset()["theta"].flatten(), torch.tensor([0.1, 0.2, 0.3]))
    env.transform.unfix()
    theta = env.reset()["theta"].flatten()
    assert not torch.allclose(theta, torch.tensor([0.1, 0.2, 0.3]))
    with pytest.raises(ValueError, match="theta must lie in"):
        env.transform.fix(1.5)
    with pytest.raises(ValueError, match="shape"):
        env.transform.fix(torch.tensor([0.1, 0.2]))


@pytest.mark.parametrize("psi", [[0.0, 1.0], [1.0, 9.0], [1.0], [[1.0, 2.0]]])
def test_bad_psi_raises(psi):
    t = SampleEnvVariable(BetaVariable())
    with pytest.raises(ValueError, match="psi"):
        t.set_psi(psi)
    with pytest.raises(ValueError, match="psi"):
        SampleEnvVariable(BetaVariable(), psi=psi)


def test_bad_variable_raises():
    with pytest.raises(ValueError, match="variable must be an EnvVariable"):
        SampleEnvVariable("beta")


def test_state_dict_restores_psi_generator_and_theta():
    env, var = make_env("cliff_walker", 4, seed=0)
    env.transform.set_psi([0.5, 3.0])
    env.reset()
    env.transform.fix(torch.tensor([0.1, 0.2, 0.3, 0.4]))
    state = env.transform.state_dict()
    other, _ = make_env("cliff_walker", 4, seed=7)
    other.transform.load_state_dict(state)
    assert torch.equal(other.transform.psi, env.transform.psi)
    assert torch.equal(other.transform.theta, env.transform.theta) and other.transform.is_fixed
    env.transform.unfix()
    other.transform.unfix()
    assert torch.equal(env.reset()["theta"], other.reset()["theta"])  # the same generator state
    with pytest.raises(ValueError, match="missing"):
        other.transform.set_extra_state({"psi": torch.ones(2)})


@pytest.mark.parametrize("batched", ["serial", "parallel"])
def test_a_sampler_inside_batched_env_workers_is_refused_where_the_env_is_built(batched):
    """Workers would hold copies of one generator (the same θ everywhere): TorchRL's worker check refuses the
    sampler when the SerialEnv / ParallelEnv is built, in the calling process, not as a dead worker later."""
    from torchrl.envs import ParallelEnv, SerialEnv

    def make():
        return TransformedEnv(CliffWalkerEnv(2), SampleEnvVariable(BetaVariable(), seed=0))

    cls = SerialEnv if batched == "serial" else ParallelEnv
    with pytest.raises(ValueError, match="SampleEnvVariable inside the workers of a SerialEnv / ParallelEnv"):
        env = cls(2, make)
        env.reset()


def test_theta_key_is_honoured_through_sampler_estimator_and_loss(renamed_theta_env):
    """θ under another key ("mass"): the sampler writes it, ExpectedReturn estimates J with it, and TRPOLoss
    refuses an actor that reads it."""
    from torchrl_fpo.evaluation import ExpectedReturn
    from torchrl_fpo.models import make_actor, make_critic
    from torchrl_fpo.objectives import TRPOLoss

    var = DiscreteVariable([1.0, 3.0], [0.75, 0.25])
    env = TransformedEnv(renamed_theta_env(4, lambda m: m**2), SampleEnvVariable(var, seed=0, theta_key="mass"))
    td = env.reset()
    assert "mass" in td.keys() and "theta" not in td.keys()
    est = ExpectedReturn(lambda b: renamed_theta_env(b, lambda m: m**2), var, max_steps=2, theta_key="mass")
    res = est(lambda t: t.set("action", torch.zeros(*t.batch_size, 1)))
    assert res.value == pytest.approx(0.75 * 1 + 0.25 * 9)
    actor = make_actor(env, obs_key="observation")
    reads_mass = make_actor(env, obs_key="mass")
    with pytest.raises(ValueError, match="must not read 'mass'"):
        TRPOLoss(reads_mass, make_critic(env, in_keys=("observation", "mass")), theta_key="mass")
    TRPOLoss(actor, make_critic(env, in_keys=("observation", "mass")), theta_key="mass")
