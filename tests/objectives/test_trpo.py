import pytest
import torch
from tensordict import TensorDict

from torchrl_fpo.collectors import EpisodeBatchCollector
from torchrl_fpo.envs import CliffWalkerEnv, make_env
from torchrl_fpo.evaluation import ExpectedReturn
from torchrl_fpo.models import count_parameters, make_actor, make_critic
from torchrl_fpo.objectives import TRPOLoss
from torchrl_fpo.objectives.functional import flatten
from torchrl_fpo.schedules import NaiveSchedule
from torchrl_fpo.trainer import FPOTrainer


def _setup(seed=0, rows=8, horizon=100, fall_reward=-5000.0):
    torch.manual_seed(seed)
    env, var = make_env("cliff_walker", rows, seed=seed, fall_reward=fall_reward, horizon=horizon)
    actor = make_actor(env)
    critic = make_critic(env)
    return env, var, actor, critic


def _batch(env, actor, seed=0):
    torch.manual_seed(seed)
    col = EpisodeBatchCollector(
        env, actor, batch_size=env.batch_size[0] * env.base_env.horizon, horizon=env.base_env.horizon
    )
    b = col.collect()
    col.shutdown()
    return b


def test_paper_policy_has_47_parameters():
    env, _, actor, _ = _setup()
    assert count_parameters(actor) == 47


def test_accepted_step_respects_trust_region_and_improves():
    env, _, actor, critic = _setup()
    loss = TRPOLoss(actor, critic, max_kl=0.01)
    batch = _batch(env, actor)
    loss.compute_advantage(batch)
    before = loss(batch)
    out = loss.actor_step(batch)
    after = loss(batch)
    assert out["accepted"]
    # measured again, independently of the line search's own bookkeeping
    assert after["kl"] <= 0.01 + 1e-6
    assert -after["loss_objective"] > -before["loss_objective"]
    assert after["kl"].item() == pytest.approx(out["kl"].item(), rel=1e-4)
    assert (-after["loss_objective"] + before["loss_objective"]).item() == pytest.approx(
        out["improvement"].item(), rel=1e-3
    )
    assert 0 < out["step_fraction"] <= 1


def test_rejected_step_restores_parameters_exactly():
    class NeverInside(TRPOLoss):
        @staticmethod
        def _kl(old, new):  # every line-search candidate is outside the trust region
            kl = TRPOLoss._kl(old, new)
            return kl if torch.is_grad_enabled() else kl + 1.0

    env, _, actor, critic = _setup()
    loss = NeverInside(actor, critic)
    batch = _batch(env, actor)
    loss.compute_advantage(batch)
    theta0 = flatten([p.detach().clone() for p in actor.parameters()])
    out = loss.actor_step(batch)
    assert not out["accepted"] and out["step_fraction"] == 0 and out["backtracks"] == loss.max_backtracks
    assert torch.equal(flatten([p.detach() for p in actor.parameters()]), theta0)


def test_weights_scale_the_surrogate():
    env, _, actor, critic = _setup()
    loss = TRPOLoss(actor, critic)
    batch = _batch(env, actor)
    loss.compute_advantage(batch)
    params = list(actor.parameters())

    def grad():
        return flatten(torch.autograd.grad(loss(batch)["loss_objective"], params))

    g1 = grad()
    batch.set("weight", torch.full((batch.shape[0], 1), 3.0))
    assert torch.allclose(grad(), 3 * g1, rtol=1e-4, atol=1e-7)
    w = torch.zeros(batch.shape[0], 1)
    w[::2] = 1.0
    batch.set("weight", w)
    g_half = grad()
    batch.set("weight", 1 - w)
    assert torch.allclose(g_half + grad(), g1, rtol=1e-4, atol=1e-7)  # weights act per sample
    batch.set("weight", torch.zeros(batch.shape[0], 1))
    theta0 = flatten([p.detach().clone() for p in actor.parameters()])
    out = loss.actor_step(batch)  # zero gradient: no step
    assert not out["accepted"]
    assert torch.equal(flatten([p.detach() for p in actor.parameters()]), theta0)


def test_gae_on_concatenated_trajectories():
    """λ = 1: advantage = discounted return-to-go (bootstrapped at truncation) − V."""
    env, _, actor, critic = _setup()
    loss = TRPOLoss(actor, critic, gamma=0.9, lmbda=1.0)
    torch.nn.init.zeros_(critic.module.net.mlp[-1].weight)
    torch.nn.init.constant_(critic.module.net.mlp[-1].bias, 0.5)
    loss.return_scale.loc.fill_(1.0)
    loss.return_scale.scale.fill_(2.0)  # V ≡ 0.5·2 + 1 = 2 everywhere
    r = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0])
    done = torch.tensor([False, False, True, False, True])
    term = torch.tensor([False, False, True, False, False])  # traj 2 is truncated: bootstrap V = 2
    N = 5
    td = TensorDict(
        {
            "observation": torch.zeros(N, 1),
            "theta": torch.zeros(N, 1),
            "next": {
                "observation": torch.zeros(N, 1),
                "theta": torch.zeros(N, 1),
                "reward": r.unsqueeze(-1),
                "done": done.unsqueeze(-1),
                "terminated": term.unsqueeze(-1),
            },
        },
        [N],
    )
    loss.compute_advantage(td)
    g = 0.9
    expected = torch.tensor([1 + g * 2 + g * g * 3, 2 + g * 3, 3.0, 4 + g * 5 + g * g * 2, 5 + g * 2])
    assert torch.allclose(td["value_target"].squeeze(-1), expected, atol=1e-5)
    assert torch.allclose(td["advantage"].squeeze(-1), expected - 2, atol=1e-5)


@pytest.mark.parametrize("bootstrap_truncated", [True, False])
def test_gae_over_episode_rows_equals_gae_over_the_concatenated_batch(bootstrap_truncated):
    """compute_advantage lays the episodes out as rows for GAE: against TorchRL's GAE run on the flat batch
    itself, bit for bit, on a batch with falls (terminations) and time-limit ends; a batch cut short (no final
    done) goes to GAE as it is."""
    env, _, actor, critic = _setup(rows=6, horizon=60)
    batch = _batch(env, actor)
    done, terminated = batch.get(("next", "done")).clone(), batch.get(("next", "terminated")).clone()
    for k in (9, 25, 130, 131, 200):  # falls: episodes of 10, 16, 1 step... split out of the time-limit ones
        done[k] = terminated[k] = True
    batch.set(("next", "done"), done)
    batch.set(("next", "terminated"), terminated)
    assert (~terminated & done).any()  # and time-limit ends remain
    loss = TRPOLoss(actor, critic, bootstrap_truncated=bootstrap_truncated)
    for cut in (batch, batch[:-7]):
        ours = cut.clone()
        loss.compute_advantage(ours)
        ref = cut.clone()
        ref.set("state_value", ours.get("state_value"))
        ref.set(("next", "state_value"), ours.get(("next", "state_value")))
        loss._value_estimator(ref)
        assert torch.equal(ours.get("advantage"), ref.get("advantage"))
        assert torch.equal(ours.get("value_target"), ref.get("value_target"))


def test_without_bootstrapping_a_truncated_episode_ends_at_the_horizon():
    """bootstrap_truncated=False: the same batch as above, but the truncated trajectory's last step
    is terminal (the return after the horizon is 0, not V)."""
    env, _, actor, critic = _setup()
    loss = TRPOLoss(actor, critic, gamma=0.9, lmbda=1.0, bootstrap_truncated=False)
    torch.nn.init.zeros_(critic.module.net.mlp[-1].weight)
    torch.nn.init.constant_(critic.module.net.mlp[-1].bias, 0.5)
    loss.return_scale.loc.fill_(1.0)
    loss.return_scale.scale.fill_(2.0)  # V ≡ 2
    r = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0])
    done = torch.tensor([False, False, True, False, True])
    term = torch.tensor([False, False, True, False, False])
    N = 5
    td = TensorDict(
        {
            "observation": torch.zeros(N, 1),
            "theta": torch.zeros(N, 1),
            "next": {
                "observation": torch.zeros(N, 1),
                "theta": torch.zeros(N, 1),
                "reward": r.unsqueeze(-1),
                "done": done.unsqueeze(-1),
                "terminated": term.unsqueeze(-1),
            },
        },
        [N],
    )
    loss.compute_advantage(td)
    g = 0.9
    expected = torch.tensor([1 + g * 2 + g * g * 3, 2 + g * 3, 3.0, 4 + g * 5, 5.0])
    assert torch.allclose(td["value_target"].squeeze(-1), expected, atol=1e-5)
    assert torch.equal(td["next", "terminated"].squeeze(-1), term)  # the batch itself is unchanged
    # GAE λ < 1 on the same batch, by the recursion A_t = δ_t + γλ A_{t+1} within each trajectory
    loss = TRPOLoss(actor, critic, gamma=0.9, lmbda=0.5, bootstrap_truncated=False)
    loss.return_scale.loc.fill_(1.0)
    loss.return_scale.scale.fill_(2.0)
    loss.compute_advantage(td)
    v, lam = 2.0, 0.5
    adv = [0.0] * N
    for t in reversed(range(N)):
        last = bool(done[t])
        delta = r[t].item() + (0.0 if last else g * v) - v
        adv[t] = delta + (0.0 if last else g * lam * adv[t + 1])
    assert torch.allclose(td["advantage"].squeeze(-1), torch.tensor(adv), atol=1e-5)


def test_critic_fits_standardised_targets():
    """Targets of a large scale that depend on the observation and θ: the fit must explain them."""
    env, _, actor, critic = _setup()
    loss = TRPOLoss(actor, critic, critic_epochs=30, critic_lr=3e-3)
    g = torch.Generator().manual_seed(0)
    N = 4096
    obs, theta = torch.rand(N, 1, generator=g) * 2 - 0.5, torch.rand(N, 1, generator=g)
    target = 5000.0 + 2000.0 * obs - 3000.0 * theta**2
    batch = TensorDict({"observation": obs, "theta": theta, "value_target": target}, [N])
    out = loss.fit_critic(batch, generator=g)
    assert loss.return_scale.loc.item() == pytest.approx(target.mean().item(), rel=1e-5)
    assert loss.return_scale.scale.item() == pytest.approx(target.std().item(), rel=1e-5)
    assert out["loss_critic"] < 0.02  # in units of the targets' variance
    pred = loss.value(batch)  # back in return units
    assert ((pred - target) ** 2).mean().sqrt() < 0.15 * target.std()


def test_critic_fit_equals_a_plain_adam_loop_bit_for_bit():
    """Computed another way: the same minibatches of the whole batch (every key), per-parameter Adam
    (foreach=False), the standardised MSE written out on the inner network; the fitted parameters must be
    identical, and the critic's scale is the batch's target mean / std."""
    import copy

    env, _, actor, critic = _setup()
    batch = _batch(env, actor)
    loss = TRPOLoss(actor, critic, critic_epochs=3, critic_minibatch=64)
    loss.compute_advantage(batch)
    ref = copy.deepcopy(loss.critic_network)
    opt = torch.optim.Adam(ref.parameters(), lr=1e-3, foreach=False)
    flat = batch.reshape(-1)
    target = flat.get("value_target")
    loc, scale = target.mean(), target.std()
    g = torch.Generator().manual_seed(5)
    for _ in range(3):
        perm = torch.randperm(flat.shape[0], generator=g)
        for i in range(0, flat.shape[0], 64):
            mb = flat[perm[i : i + 64]]
            pred = ref.module.net(*[mb.get(k) for k in ref.in_keys])
            err = ((pred - (mb.get("value_target") - loc) / scale) ** 2).mean()
            opt.zero_grad()
            err.backward()
            opt.step()
    loss.fit_critic(batch, generator=torch.Generator().manual_seed(5))
    for a, b in zip(loss.critic_network.module.net.parameters(), ref.module.net.parameters(), strict=True):
        assert torch.equal(a, b)
    assert loss.return_scale.loc == loc and loss.return_scale.scale == scale
    # the critic reads in return units: its output is loc + scale · the inner network's
    x = [flat.get(k) for k in loss.critic_network.in_keys]
    assert torch.equal(
        loss.critic_network(flat.select(*loss.critic_network.in_keys).copy()).get("state_value"),
        loss.critic_network.module.net(*x) * scale + loc,
    )


def test_a_critic_of_several_modules_is_refused_by_name():
    from tensordict.nn import TensorDictSequential

    env, _, actor, critic = _setup()
    with pytest.raises(ValueError, match="critic_network must be a TensorDictModule over one torch module"):
        TRPOLoss(actor, TensorDictSequential(critic))


def test_trpo_learns_the_nosre_cliff_walker():
    """The no-SRE walker (horizon 200): walking right pays. 10 iterations of 2,000 steps must gain
    at least 100 in J with this seed (measured: from -25 to 173)."""
    torch.manual_seed(0)
    env, var = make_env("cliff_walker_nosre", 10, seed=0, horizon=200)
    actor, critic = make_actor(env), make_critic(env)
    loss = TRPOLoss(actor, critic)
    ev = ExpectedReturn(
        lambda b: CliffWalkerEnv(b, fall_reward=0.0, horizon=200, seed=1), var, max_steps=200, max_nodes=15, seed=2
    )
    j0 = ev(actor).value
    trainer = FPOTrainer(
        env=env,
        actor=actor,
        loss=loss,
        schedule=NaiveSchedule(var),
        evaluator=ev,
        iterations=10,
        batch_size=2000,
        horizon=200,
        progress=False,
        seed=0,
    )
    hist = trainer.train()
    trainer.shutdown()
    assert hist[-1]["J"] > j0 + 100, (j0, [round(h["J"]) for h in hist])
    assert all(h["kl"] <= 0.01 + 1e-6 for h in hist)


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(max_kl=0.0), "max_kl"),
        (dict(cg_iters=0), "cg_iters"),
        (dict(backtrack_ratio=1.0), "backtrack_ratio"),
        (dict(gamma=1.5), "gamma"),
        (dict(lmbda=-0.1), "lmbda"),
        (dict(critic_lr=-1.0), "critic_lr"),
        (dict(max_backtracks=2.5), "max_backtracks"),
        (dict(cg_damping=-1.0), "cg_damping"),
        (dict(bootstrap_truncated=1), "bootstrap_truncated must be a bool"),
    ],
)
def test_bad_arguments(kw, match):
    env, _, actor, critic = _setup()
    with pytest.raises(ValueError, match=match):
        TRPOLoss(actor, critic, **kw)


def test_actor_must_not_see_theta():
    env, _, _, critic = _setup()
    from torchrl_fpo.models import make_actor as mk

    bad = mk(env, obs_key="theta")
    with pytest.raises(ValueError, match="must not read 'theta'"):
        TRPOLoss(bad, critic)
    with pytest.raises(ValueError, match="ProbabilisticActor"):
        TRPOLoss(critic, critic)


def test_missing_advantage_is_explained():
    env, _, actor, critic = _setup()
    loss = TRPOLoss(actor, critic)
    batch = _batch(env, actor)
    with pytest.raises(KeyError, match="compute_advantage"):
        loss(batch)


@pytest.mark.slow
def test_trpo_full_horizon_nosre_reaches_400():
    """Full horizon, full batch (the paper's sizes): J > 400 within 20 iterations (measured: 501 at iteration 7)."""
    torch.manual_seed(0)
    env, var = make_env("cliff_walker_nosre", 20, seed=0)
    actor, critic = make_actor(env), make_critic(env)
    ev = ExpectedReturn(lambda b: CliffWalkerEnv(b, fall_reward=0.0, seed=1), var, max_steps=500, seed=2)
    trainer = FPOTrainer(
        env=env,
        actor=actor,
        loss=TRPOLoss(actor, critic),
        schedule=NaiveSchedule(var),
        evaluator=ev,
        iterations=20,
        batch_size=10_000,
        horizon=500,
        progress=False,
        seed=0,
    )
    hist = trainer.train()
    trainer.shutdown()
    assert max(h["J"] for h in hist) > 400, [round(h["J"]) for h in hist]


def test_loss_rejects_nan_constants_and_the_actor_as_critic(cliff4):
    actor, critic = make_actor(cliff4), make_critic(cliff4)
    with pytest.raises(ValueError, match="max_kl must be a finite number > 0"):
        TRPOLoss(actor, critic, max_kl=float("nan"))
    with pytest.raises(ValueError, match="critic_lr must be a finite number > 0"):
        TRPOLoss(actor, critic, critic_lr=float("inf"))
    with pytest.raises(ValueError, match="critic_network must be a TensorDictModule writing a value"):
        TRPOLoss(actor, actor)
    assert repr(TRPOLoss(actor, critic)).startswith("TRPOLoss(max_kl=0.01")


@pytest.mark.parametrize("bootstrap_truncated", [True, False])
def test_torchrls_gae_on_the_critic_gives_the_losss_advantages(bootstrap_truncated):
    """The critic reads in return units, so TorchRL's own GAE on it (value_network=loss.critic_network) gives
    compute_advantage's advantages and value targets once the critic is fitted (its scale far from 1); without
    bootstrapping at truncation, GAE is told that every episode end is terminal (terminated=done)."""
    from torchrl.objectives.value import GAE

    env, _, actor, critic = _setup(horizon=60)
    loss = TRPOLoss(actor, critic, gamma=0.99, lmbda=0.95, bootstrap_truncated=bootstrap_truncated)
    batch = _batch(env, actor)
    loss.compute_advantage(batch)
    loss.fit_critic(batch, generator=torch.Generator().manual_seed(0))
    loss.return_scale.loc.fill_(250.0)  # a fitted critic of returns of order hundreds
    loss.return_scale.scale.fill_(80.0)
    ours = loss.compute_advantage(batch.clone())
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=loss.critic_network)
    if not bootstrap_truncated:
        gae.set_keys(terminated="done")
    theirs = batch.clone().exclude("advantage", "value_target", "state_value", ("next", "state_value"))
    with torch.no_grad():
        gae(theirs)
    for key in ("advantage", "value_target"):
        torch.testing.assert_close(theirs.get(key), ours.get(key), rtol=1e-5, atol=1e-3)
    assert loss.in_keys[:2] == ["observation", "theta"] and "loss_objective" in loss.out_keys
