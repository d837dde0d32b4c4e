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


def test_gaussian_sampler_acts_as_the_actor_does_bit_for_bit():
    """The lean collector policy against the ProbabilisticActor it wraps: the same loc, scale and action, and
    the global RNG left in the same state, under random and deterministic exploration."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_fpo.envs import make_env
    from torchrl_fpo.models import GaussianSampler, make_actor, sampling_policy

    env, _ = make_env("cliff_walker", 6, seed=0)
    actor = make_actor(env)
    lean = sampling_policy(actor)
    assert isinstance(lean, GaussianSampler) and lean.out_keys == actor.out_keys
    td = env.reset()
    for mode in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC, ExplorationType.MEAN):
        with torch.no_grad(), set_exploration_type(mode):
            torch.manual_seed(3)
            a, after_a = actor(td.clone()), torch.randn(4)
            torch.manual_seed(3)
            b, after_b = lean(td.clone()), torch.randn(4)
        for key in ("loc", "scale", "action"):
            assert torch.equal(a[key], b[key]), (mode, key)
        assert torch.equal(after_a, after_b)
    # anything but a make_actor Gaussian is left as it is
    from tensordict.nn import TensorDictModule

    other = TensorDictModule(torch.nn.Linear(2, 1), in_keys=["observation"], out_keys=["action"])
    assert sampling_policy(other) is other


def test_collector_batches_with_the_lean_policy_equal_the_actors():
    import torch

    from torchrl_fpo.collectors import EpisodeBatchCollector
    from torchrl_fpo.envs import make_env
    from torchrl_fpo.models import make_actor

    batches = []
    for lean in (True, False):
        torch.manual_seed(0)
        env, _ = make_env("cliff_walker", 4, seed=0, horizon=50)
        actor = make_actor(env)
        col = EpisodeBatchCollector(env, actor, batch_size=200, horizon=50, lean_policy=lean)
        batches.append([col.collect() for _ in range(2)])
        col.shutdown()
    for x, y in zip(*batches):
        assert x.shape == y.shape
        for key in x.keys(True, True):
            assert torch.equal(x[key], y[key]), key
