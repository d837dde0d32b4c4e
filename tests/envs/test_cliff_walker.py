from functools import partial

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_fpo.envs import CliffWalkerEnv, make_env


def test_check_env_specs_alone():
    check_env_specs(CliffWalkerEnv(3, seed=0))


def test_check_env_specs_serial():
    check_env_specs(SerialEnv(2, partial(CliffWalkerEnv, 1, seed=0)))


def test_check_env_specs_parallel():
    env = ParallelEnv(2, partial(CliffWalkerEnv, 1, seed=0), mp_start_method="fork")
    try:
        check_env_specs(env)
    finally:
        env.close()


def _step_from(env, s, theta, a):
    B = env.batch_size[0]
    td = env.reset(TensorDict({"theta": torch.full((B, 1), theta)}, [B]))
    td.set("observation", torch.full((B, 1), s))
    td.set("action", torch.full((B, 1), a))
    return env.step(td)["next"]


@pytest.mark.parametrize("a,sign", [(0.7, 1.0), (-3.0, -1.0), (0.0, 0.0)])
def test_step_statistics(a, sign):
    env = CliffWalkerEnv(20000, seed=1)
    nxt = _step_from(env, 0.2, 0.5, a)
    d = nxt["observation"].squeeze(-1) - 0.2
    # mean 0.025·sign(a), std 0.005: 4 standard errors of the mean, 3% on the std
    assert abs(d.mean().item() - 0.025 * sign) < 4 * 0.005 / 20000**0.5
    assert d.std().item() == pytest.approx(0.005, rel=0.03)


def test_falls_exactly_at_cliff():
    env = CliffWalkerEnv(1000, seed=2, noise_std=0.005)
    theta = 0.3
    nxt = _step_from(env, 1.3 - 0.025, theta, 1.0)  # s' = 1.3 + noise: about half the rows fall
    s_next = nxt["observation"]
    fell = s_next >= 1.0 + theta
    assert 100 < fell.sum() < 900
    assert torch.equal(nxt["terminated"], fell)
    assert torch.equal(nxt["done"], fell)
    assert torch.all(nxt["reward"][fell] == -5000.0)
    assert torch.allclose(nxt["reward"][~fell], s_next[~fell])


def test_nosre_fall_reward_is_zero():
    env, _ = make_env("cliff_walker_nosre", 64, seed=0)
    assert env.base_env.fall_reward == 0.0
    nxt = _step_from(env.base_env, 2.5, 0.0, 1.0)
    assert nxt["terminated"].all() and (nxt["reward"] == 0).all()


def test_truncation_at_horizon():
    env = CliffWalkerEnv(3, seed=0, horizon=7)
    td = env.rollout(7, lambda td: td.set("action", -torch.ones(3, 1)), break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    assert not done[:, :-1].any() and done[:, -1].all()
    assert td["next", "truncated"][:, -1].all() and not td["next", "terminated"].any()
    assert (td["next", "step_count"][:, -1] == 7).all()


def test_same_seed_same_rollout():
    def roll(seed):
        env = CliffWalkerEnv(5, seed=seed)
        return env.rollout(
            50, lambda td: td.set("action", torch.sin(td["observation"] * 10)), break_when_any_done=False
        )

    a, b, c = roll(3), roll(3), roll(4)
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    assert torch.equal(a["theta"], b["theta"])
    assert not torch.equal(a["next", "observation"], c["next", "observation"])


def test_noise_groups_share_randomness():
    env = CliffWalkerEnv(6, seed=0)
    env.set_noise_groups(torch.tensor([0, 1, 2, 0, 1, 2]))
    td = env.rollout(
        20,
        lambda td: td.set("action", torch.ones(6, 1)),
        break_when_any_done=False,
        tensordict=env.reset(TensorDict({"theta": torch.ones(6, 1)}, [6])),
        auto_reset=False,
    )
    obs = td["next", "observation"]
    assert torch.equal(obs[:3], obs[3:]) and not torch.equal(obs[0], obs[1])
    with pytest.raises(ValueError, match="groups"):
        env.set_noise_groups(torch.tensor([0, 1]))


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(batch_size=0), "batch_size"),
        (dict(batch_size=(2, 2)), "batch_size"),
        (dict(horizon=0), "horizon"),
        (dict(step_size=-1.0), "step_size"),
        (dict(noise_std=-0.1), "noise_std"),
        (dict(init_low=1.0, init_high=0.0), "init_low"),
    ],
)
def test_bad_constructor(kw, match):
    kw = {"batch_size": 2, **kw}
    with pytest.raises(ValueError, match=match):
        CliffWalkerEnv(**kw)


def test_bad_theta_at_reset():
    env = CliffWalkerEnv(2)
    with pytest.raises(ValueError, match="theta must lie in"):
        env.reset(TensorDict({"theta": torch.full((2, 1), 1.5)}, [2]))


def test_make_env_rejects_unknown():
    with pytest.raises(ValueError, match="name must be one of"):
        make_env("nope")
    with pytest.raises(ValueError, match="unknown options"):
        make_env("cliff_walker", fall_rewrd=1.0)


def test_state_dict_restores_the_noise():
    env = CliffWalkerEnv(4, seed=3)
    env.set_noise_groups(torch.tensor([0, 0, 1, 1]))
    env.reset()
    state = env.state_dict()
    a = env.reset()["observation"]
    other = CliffWalkerEnv(4, seed=99)
    other.load_state_dict(state)
    assert torch.equal(other.reset()["observation"], a)
    assert torch.equal(other._noise_groups, torch.tensor([0, 0, 1, 1]))


def test_noise_of_a_group_is_the_same_at_any_batch_size():
    """Common random numbers across quadrature rounds: a 15-node and a 30-node round (m = 2) replay the same
    initial state and per-step noise for each rollout index."""
    trajectories = {}
    for K in (15, 30):
        env = CliffWalkerEnv(2 * K, seed=0)  # action 0 does not move: s_t is s_0 plus the noise so far
        env.set_noise_groups(torch.arange(2).repeat(K))
        env.set_seed(1234)
        td = env.reset(TensorDict({"theta": torch.ones(2 * K, 1)}, [2 * K]))
        states = [td["observation"]]
        for _ in range(5):
            td = env.step(td.set("action", torch.zeros(2 * K, 1)))["next"]
            states.append(td["observation"])
        trajectories[K] = torch.cat(states, -1)  # rows x steps
    a, b = trajectories[15], trajectories[30]
    for g in (0, 1):
        assert torch.equal(a[g::2], a[g].expand(15, -1)) and torch.equal(b[g::2], b[g].expand(30, -1))
        assert torch.equal(a[g], b[g])  # step by step, the same stream
    assert not torch.equal(a[0], a[1])


def test_an_action_of_the_wrong_shape_is_an_error():
    env = CliffWalkerEnv(3, seed=0)
    td = env.reset()
    with pytest.raises(ValueError, match=r"action must have shape \(3, 1\)"):
        env.step(td.set("action", torch.zeros(3, 2)))
