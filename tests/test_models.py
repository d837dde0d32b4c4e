import pytest
import torch
from torchrl.data import Categorical, OneHot
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv, DiscreteActionVecMockEnv

from torchrl_fpo.models import make_actor


def test_make_actor_refuses_a_discrete_action_space():
    env = DiscreteActionVecMockEnv()
    assert isinstance(env.action_spec, (OneHot, Categorical))
    with pytest.raises(ValueError, match="continuous action space; the env's action spec is"):
        make_actor(env)


def test_make_actor_on_a_continuous_mock_env():
    env = ContinuousActionVecMockEnv()
    actor = make_actor(env, hidden=(4,))
    td = actor(env.reset())
    assert td["action"].shape == env.action_spec.shape
    assert torch.isfinite(td["loc"]).all()
