import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_fpo.baselines import EPOpt, episode_returns
from torchrl_fpo.envs import CliffWalkerEnv, make_env
from torchrl_fpo.evaluation import ExpectedReturn
from torchrl_fpo.models import make_actor, make_critic
from torchrl_fpo.objectives import TRPOLoss
from torchrl_fpo.schedules import NaiveSchedule, ScheduleContext
from torchrl_fpo.trainer import FPOTrainer


def _batch(lengths, returns):
    """A flat batch of whole episodes with the given lengths and returns (the reward on each episode's last step)."""
    reward, done, ep = [], [], []
    for k, (n, r) in enumerate(zip(lengths, returns)):
        reward += [0.0] * (n - 1) + [r]
        done += [False] * (n - 1) + [True]
        ep += [k] * n
    N = len(reward)
    return TensorDict(
        {
            "episode": torch.tensor(ep),
            "next": {"reward": torch.tensor(reward).unsqueeze(-1), "done": torch.tensor(done).unsqueeze(-1)},
        },
        [N],
    )


def _ctx(n):
    return ScheduleContext(n - 1, 100, None)  # the context of π_{n-1}: its batch serves iteration n


def test_episode_returns_sum_each_episode():
    b = _batch([3, 1, 2], [5.0, -1.0, 2.5])
    b["next", "reward"][0] = 1.0  # a reward inside the first episode
    returns, episode = episode_returns(b)
    assert returns.tolist() == [6.0, -1.0, 2.5] and episode.tolist() == [0, 0, 0, 1, 2, 2]
    with pytest.raises(ValueError, match="whole episodes"):
        episode_returns(b[:-1])


@pytest.mark.parametrize("tail,eps", [("lower", 0.2), ("upper", 0.8), ("lower", 0.5)])
def test_keeps_exactly_the_tail_with_ties(tail, eps):
    g = np.random.default_rng(0)
    returns = np.round(g.normal(size=40), 1)  # rounded: ties with the threshold occur
    lengths = g.integers(1, 5, size=40).tolist()
    out = EPOpt(eps, tail).process(_batch(lengths, returns.tolist()), _ctx(51))
    t = np.quantile(returns, eps)
    expected = np.nonzero(returns <= t if tail == "lower" else returns >= t)[0]
    assert sorted(set(out["episode"].tolist())) == expected.tolist()
    # every kept episode is whole
    assert out.shape[0] == sum(lengths[k] for k in expected)


def test_ties_at_the_threshold_are_all_kept():
    out = EPOpt(0.2, "lower").process(_batch([1] * 5, [1.0, 1.0, 1.0, 2.0, 3.0]), _ctx(60))
    assert out["episode"].tolist() == [0, 1, 2]  # threshold 1.0: the three tied episodes
    out = EPOpt(0.8, "upper").process(_batch([1] * 5, [0.0, 1.0, 3.0, 3.0, 3.0]), _ctx(60))
    assert out["episode"].tolist() == [2, 3, 4]


def test_nothing_is_dropped_during_the_warmup():
    b = _batch([2, 2, 2], [1.0, 2.0, 3.0])
    ep = EPOpt(0.2, "lower", warmup=50)
    assert ep.process(b, _ctx(50)).shape[0] == 6 and ep.diagnostics()["epopt_kept_fraction"] == 1.0
    assert ep.process(b, _ctx(51))["episode"].unique().tolist() == [0]


def test_the_critic_is_fitted_on_the_whole_batch_and_the_policy_step_on_the_tail():
    torch.manual_seed(0)
    env, var = make_env("cliff_walker", 4, seed=0, horizon=40)
    actor, critic = make_actor(env), make_critic(env)
    loss = TRPOLoss(actor, critic)
    ev = ExpectedReturn(lambda b: CliffWalkerEnv(b, horizon=40, seed=1), var, max_steps=40, max_nodes=15, seed=3)
    tr = FPOTrainer(
        env=env,
        actor=actor,
        loss=loss,
        schedule=NaiveSchedule(var),
        evaluator=ev,
        iterations=2,
        batch_size=320,
        horizon=40,
        processor=EPOpt(0.5, "lower", warmup=1),
        progress=False,
    )
    sizes = {}
    for name in ("actor_step", "fit_critic"):
        fn = getattr(loss, name)
        setattr(
            loss,
            name,
            lambda td, *a, _f=fn, _n=name, **k: sizes.setdefault(_n, []).append(td.shape[0]) or _f(td, *a, **k),
        )
    rows = tr.train()
    tr.shutdown()
    assert sizes["actor_step"][0] == sizes["fit_critic"][0] == rows[0]["batch_steps"]  # warm-up: everything
    assert sizes["fit_critic"][1] == rows[1]["batch_steps"] > sizes["actor_step"][1]  # then only the tail
    assert 0 < rows[1]["epopt_kept_fraction"] < 1


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="epsilon must be"):
        EPOpt(1.0)
    with pytest.raises(ValueError, match="tail must be"):
        EPOpt(0.2, "middle")
    with pytest.raises(ValueError, match="warmup must be"):
        EPOpt(0.2, warmup=-1)
