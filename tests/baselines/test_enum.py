import pytest
import torch
from tensordict import TensorDict

from torchrl_fpo.baselines import Enum
from torchrl_fpo.envs import make_env
from torchrl_fpo.models import make_actor, make_critic
from torchrl_fpo.objectives import TRPOLoss
from torchrl_fpo.objectives.functional import flatten
from torchrl_fpo.schedules import ScheduleContext
from torchrl_fpo.trainer import EpisodeBatchCollector


def test_rows_are_split_over_the_support_and_weights_enumerate():
    env, var = make_env("half_cheetah_sre", 4, seed=0, horizon=10)
    actor = make_actor(env, hidden=(8,), activation="relu")
    enum = Enum()
    ctx = ScheduleContext(0, 1)
    enum.before_collect(env.transform, ctx)
    col = EpisodeBatchCollector(env, actor, batch_size=40, horizon=10)
    batch = col.collect()
    col.shutdown()
    theta = batch["theta"].squeeze(-1)
    assert (theta == 2.0).sum() == (theta == 4.0).sum() == 20  # rows 0, 2: θ = 2; rows 1, 3: θ = 4
    batch = enum.process(batch, ctx)
    w = batch["weight"].squeeze(-1)
    assert torch.allclose(w[theta == 2.0], torch.full((20,), 0.98 * 2))
    assert torch.allclose(w[theta == 4.0], torch.full((20,), 0.02 * 2))
    # the weighted mean of any per-sample quantity is Σ_l p_l · mean_l
    x = torch.randn(40)
    assert (w * x).mean().item() == pytest.approx(0.98 * x[theta == 2].mean().item() + 0.02 * x[theta == 4].mean().item(),
                                                  rel=1e-5)
    assert enum.diagnostics() == {"enum_steps_theta2": 20.0, "enum_steps_theta4": 20.0}


def test_uneven_split_still_enumerates():
    enum = Enum()
    enum._probs = {0.0: 0.95, 1.0: 0.05}
    theta = torch.tensor([0.0] * 30 + [1.0] * 10)
    b = enum.process(TensorDict({"theta": theta.unsqueeze(-1)}, [40]), ScheduleContext(0, 1))
    w = b["weight"].squeeze(-1)
    assert w[:30].sum().item() == pytest.approx(0.95 * 40) and w[30:].sum().item() == pytest.approx(0.05 * 40)


def test_enum_gradient_is_the_probability_weighted_sum():
    """With Enum's weights, the surrogate gradient equals Σ_l p_l ∇L_l computed per value."""
    env, var = make_env("half_cheetah_sre", 4, seed=0, horizon=10)
    torch.manual_seed(0)
    actor, critic = make_actor(env, hidden=(8,), activation="relu"), make_critic(env, hidden=(8,))
    loss = TRPOLoss(actor, critic)
    enum = Enum()
    enum.before_collect(env.transform, ScheduleContext(0, 1))
    col = EpisodeBatchCollector(env, actor, batch_size=40, horizon=10)
    batch = col.collect()
    col.shutdown()
    loss.compute_advantage(batch)
    adv = batch["advantage"]
    batch.set("advantage", (adv - adv.mean()) / adv.std())  # normalise once, so the per-value parts agree
    loss.normalize_advantage = False
    params = list(actor.parameters())
    grad = lambda td: flatten(torch.autograd.grad(loss(td)["loss_objective"], params))  # noqa: E731
    g_enum = grad(enum.process(batch.clone(), ScheduleContext(0, 1)))
    theta = batch["theta"].squeeze(-1)
    g_sum = 0.98 * grad(batch[theta == 2.0].exclude("weight")) + 0.02 * grad(batch[theta == 4.0].exclude("weight"))
    assert torch.allclose(g_enum, g_sum, rtol=1e-4, atol=1e-7)


def test_enum_needs_a_discrete_variable():
    env, _ = make_env("cliff_walker", 2, seed=0)
    with pytest.raises(ValueError, match="discrete"):
        Enum().before_collect(env.transform, ScheduleContext(0, 1))
    with pytest.raises(RuntimeError, match="before_collect"):
        Enum().process(TensorDict({"theta": torch.zeros(2, 1)}, [2]), ScheduleContext(0, 1))
