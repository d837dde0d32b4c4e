"""PPOLoss: TorchRL's ClipPPOLoss on the FPO loop's batches, checked against the clipped surrogate written out."""

import pytest
import torch
from torchrl.objectives import ClipPPOLoss

from torchrl_fpo.collectors import EpisodeBatchCollector
from torchrl_fpo.envs import make_env
from torchrl_fpo.models import make_actor, make_critic
from torchrl_fpo.objectives import PPOLoss
from torchrl_fpo.objectives.functional import flatten


def _setup(seed=0, rows=4, horizon=50, **kw):
    torch.manual_seed(seed)
    env, var = make_env("cliff_walker", rows, seed=seed, horizon=horizon)
    actor, critic = make_actor(env), make_critic(env)
    loss = PPOLoss(actor, critic, **kw)
    col = EpisodeBatchCollector(env, actor, batch_size=rows * horizon, horizon=horizon)
    batch = col.collect()
    col.shutdown()
    loss.compute_advantage(batch)
    return loss, batch


def test_the_objective_is_torchrls_clipped_surrogate_with_the_batchs_weights():
    loss, batch = _setup(clip_epsilon=0.1)
    assert isinstance(loss.clip_loss, ClipPPOLoss)
    with torch.no_grad():  # move the policy away from the behaviour policy so ratios leave the clip range
        for p in loss.actor_network.parameters():
            p.add_(0.3 * torch.randn_like(p))
    w = torch.rand(batch.shape[0], 1)
    batch.set("weight", w)
    got = loss(batch)["loss_objective"]
    # written out: r = π/π_old, −mean_i w_i · min(r_i Â_i, clip(r_i, 1 ± ε) Â_i), Â normalised over the batch
    actor = loss.actor_network
    new = actor.get_dist(batch.select(*actor.in_keys).copy())
    old = actor.build_dist_from_params(batch.select(*actor.dist_params_keys))
    a = batch.get("action")
    r = torch.exp(new.log_prob(a).reshape(-1) - old.log_prob(a).reshape(-1))
    adv = batch.get("advantage").reshape(-1)
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    ref = -(w.reshape(-1) * torch.minimum(r * adv, r.clamp(0.9, 1.1) * adv)).mean()
    assert (r - r.clamp(0.9, 1.1)).abs().max() > 0  # some ratios are clipped
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-6)


def test_an_update_raises_the_surrogate_and_reports_its_columns():
    loss, batch = _setup(epochs=4, minibatch=50)
    before = flatten([p.detach() for p in loss.actor_network.parameters()]).clone()
    surr0 = -loss(batch)["loss_objective"]
    row = loss.update_policy(batch, generator=torch.Generator().manual_seed(0))
    assert list(row) == list(PPOLoss.metrics_columns) and row["epochs"] == 4
    assert row["kl"] > 0 and 0 <= row["clip_fraction"] <= 1
    assert -loss(batch)["loss_objective"] > surr0
    assert not torch.equal(before, flatten([p.detach() for p in loss.actor_network.parameters()]))


def test_the_kl_stop_ends_the_epochs_early():
    loss, batch = _setup(epochs=8, minibatch=20, lr=1e-2, target_kl=1e-6)
    row = loss.update_policy(batch, generator=torch.Generator().manual_seed(0))
    assert row["epochs"] == 1 and row["kl"] > 1.5e-6


def test_the_same_generator_gives_the_same_update_and_the_state_restores_both_optimisers():
    import copy

    loss, batch = _setup(epochs=2, minibatch=30)
    twin = copy.deepcopy(loss)
    loss.update_policy(batch, generator=torch.Generator().manual_seed(3))
    twin.update_policy(batch, generator=torch.Generator().manual_seed(3))
    for a, b in zip(loss.state_dict().values(), twin.state_dict().values()):
        if isinstance(a, torch.Tensor):
            assert torch.equal(a, b)
    state = loss.state_dict()
    assert set(state["_extra_state"]) == {"actor_optimizer", "critic_optimizer"}
    fresh, _ = _setup(epochs=2, minibatch=30)
    fresh.load_state_dict(state)
    assert fresh.actor_optimizer.state_dict()["state"].keys() == loss.actor_optimizer.state_dict()["state"].keys()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"clip_epsilon": 0}, "clip_epsilon must be a finite number > 0"),
        ({"epochs": 0}, "epochs must be an int > 0"),
        ({"minibatch": 2.5}, "minibatch must be an int > 0"),
        ({"target_kl": -1.0}, "target_kl must be a finite number > 0"),
        ({"entropy_coeff": -0.1}, "entropy_coeff must be a finite number >= 0"),
        ({"lmbda": 2}, "lmbda must be a number in"),
    ],
)
def test_bad_options_are_named(kwargs, message):
    env, _ = make_env("cliff_walker", 1, seed=0, horizon=10)
    with pytest.raises(ValueError, match=message):
        PPOLoss(make_actor(env), make_critic(env), **kwargs)


def test_torchrls_gae_on_the_critic_gives_the_losss_advantages():
    from torchrl.objectives.value import GAE

    loss, batch = _setup()
    loss.fit_critic(batch, generator=torch.Generator().manual_seed(0))
    loss.return_scale.loc.fill_(-120.0)
    loss.return_scale.scale.fill_(40.0)
    ours = loss.compute_advantage(batch.clone())
    gae = GAE(gamma=loss.gamma, lmbda=loss.lmbda, value_network=loss.critic_network)
    gae.set_keys(terminated="done")  # bootstrap_truncated=False: every episode end is terminal
    theirs = batch.clone().exclude("advantage", "value_target", "state_value", ("next", "state_value"))
    with torch.no_grad():
        gae(theirs)
    for key in ("advantage", "value_target"):
        torch.testing.assert_close(theirs.get(key), ours.get(key), rtol=1e-5, atol=1e-3)
