"""SetThetaAtReset: θ reaches a gymnasium simulator, per row, in a SerialEnv and a ParallelEnv of two workers."""

import pytest
import torch
from torchrl.envs import GymEnv, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_fpo.adapters import SetThetaAtReset
from torchrl_fpo.transforms import SampleEnvVariable
from torchrl_fpo.variables import BetaVariable


def _masses(env):
    inner = env.base_env
    if isinstance(inner, SerialEnv):
        return [e.transform.simulator().m for e in inner._envs]
    return [p.m for p in inner.transform.simulator()]  # ParallelEnv: each worker's simulator, fetched


@pytest.mark.parametrize("kind", [SerialEnv, ParallelEnv])
def test_each_row_gets_its_theta(pendulum_maker, kind):
    env = TransformedEnv(kind(2, pendulum_maker), SampleEnvVariable(BetaVariable((2.0, 2.0)), seed=0))
    try:
        td = env.reset()
        theta = td["theta"].flatten()
        assert theta[0] != theta[1]
        assert _masses(env) == pytest.approx((0.5 + theta).tolist())
        env.transform.set_psi([0.5, 0.5])
        reset = torch.tensor([[False], [True]])  # only row 1 starts a new episode: only its mass changes
        td = env.reset(td.set("_reset", reset))
        new = env.transform.theta.flatten()
        assert new[0] == theta[0] and new[1] != theta[1]
        assert _masses(env) == pytest.approx((0.5 + new).tolist())
        check_env_specs(env)
    finally:
        env.close()


def test_without_an_adapter_a_gym_env_is_refused(pendulum_maker):
    env = TransformedEnv(SerialEnv(2, lambda: GymEnv("Pendulum-v1")), SampleEnvVariable(BetaVariable(), seed=0))
    with pytest.raises(ValueError, match="does not list 'theta' in its state spec"):
        env.reset()  # refused before any worker starts


def test_bad_use_is_named(pendulum_maker):
    single = pendulum_maker()
    with pytest.raises(ValueError, match="the reset carries no 'theta'"):
        single.reset()
    with pytest.raises(ValueError, match="set_theta must be callable"):
        SetThetaAtReset("mass")
    with pytest.raises(ValueError, match="theta_dim must be a positive int"):
        SetThetaAtReset(lambda s, t: None, theta_dim=0)
    assert repr(single.transform) == "SetThetaAtReset(set_theta=_set_pendulum_mass, theta_dim=1)"
