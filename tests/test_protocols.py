from functools import partial

import pytest
from torchrl.envs import SerialEnv

from torchrl_fpo.envs import CliffWalkerEnv
from torchrl_fpo.envs.mujoco import HalfCheetahSRE, MujocoTaskEnv
from torchrl_fpo.evaluation import ExpectedReturn
from torchrl_fpo.models import make_actor
from torchrl_fpo.protocols import SupportsEpisodeQuota, SupportsNoiseGroups, supports
from torchrl_fpo.variables import BetaVariable


def test_capabilities_are_read_from_the_class():
    assert supports(CliffWalkerEnv(2), SupportsNoiseGroups) and not supports(CliffWalkerEnv(2), SupportsEpisodeQuota)
    env = MujocoTaskEnv(HalfCheetahSRE(), 2)
    assert supports(env, SupportsNoiseGroups) and supports(env, SupportsEpisodeQuota)
    env.close()
    serial = SerialEnv(2, partial(CliffWalkerEnv, 1))  # unstarted: probing it through forwarding recursed before
    assert not supports(serial, SupportsNoiseGroups)
    with pytest.raises(ValueError, match="capability must be a protocol class"):
        supports(serial, int)


def test_expected_return_on_an_unstarted_serial_env():
    var = BetaVariable((2.0, 1.0))
    actor = make_actor(CliffWalkerEnv(1))
    est = ExpectedReturn(
        lambda b: SerialEnv(b, partial(CliffWalkerEnv, 1, horizon=20)), var, max_steps=20, max_nodes=15
    )
    res = est(actor)
    assert res.rollouts.shape[0] == 30 and res.num_steps > 0
    est.close()
