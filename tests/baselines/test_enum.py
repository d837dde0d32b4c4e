import pytest
import torch
from tensordict import TensorDict

from torchrl_fpo.baselines import Enum
from torchrl_fpo.collectors import EpisodeBatchCollector
from torchrl_fpo.envs import make_env
from torchrl_fpo.models import make_actor, make_critic
from torchrl_fpo.objectives import TRPOLoss
from torchrl_fpo.objectives.functional import flatten
from torchrl_fpo.schedules import ScheduleContext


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
    x = torch.randn(40, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert (w.double() * x).mean().item() == pytest.approx(
        0.98 * x[theta == 2].mean().item() + 0.02 * x[theta == 4].mean().item(), rel=1e-6, abs=1e-9
    )
    assert enum.diagnostics() == {
        "enum_episodes_theta2": 2.0,
        "enum_steps_theta2": 20.0,
        "enum_episodes_theta4": 2.0,
        "enum_steps_theta4": 20.0,
    }


def _episodes(lengths_by_theta: list[tuple[float, int]]) -> TensorDict:
    """A flat batch of whole episodes: one (θ, length) pair per episode, done on each episode's last step."""
    theta, done = [], []
    for v, n in lengths_by_theta:
        theta += [v] * n
        done += [False] * (n - 1) + [True]
    return TensorDict(
        {"theta": torch.tensor(theta).unsqueeze(-1), "next": {"done": torch.tensor(done).unsqueeze(-1)}}, [len(theta)]
    )


def test_weights_count_episodes_not_steps():
    """Fragile episodes that end early must not gain weight: the surrogate is Σ_l p_l · (per-episode mean)_l."""
    enum = Enum()
    enum._probs = {(0.0,): 0.95, (1.0,): 0.05}
    # θ = 0: 3 episodes of 10 steps; θ = 1: 5 episodes of 2 steps (interleaved, as rows are concatenated)
    spec = [(0.0, 10), (1.0, 2), (1.0, 2), (0.0, 10), (1.0, 2), (1.0, 2), (0.0, 10), (1.0, 2)]
    b = enum.process(_episodes(spec), ScheduleContext(0, 1))
    w = b["weight"].squeeze(-1)
    theta = b["theta"].squeeze(-1)
    assert torch.allclose(w[theta == 0], torch.full((30,), 0.95 * 8 / 3))
    assert torch.allclose(w[theta == 1], torch.full((10,), 0.05 * 8 / 5))
    # the step-averaged weighted sum, computed another way: per-episode sums, averaged per θ, mixed by p
    x = torch.randn(40, dtype=torch.float64)
    sums, i = {0.0: [], 1.0: []}, 0
    for v, n in spec:
        sums[v].append(float(x[i : i + n].sum()))
        i += n
    mixture = 0.95 * sum(sums[0.0]) / 3 + 0.05 * sum(sums[1.0]) / 5
    assert (w.double() * x).mean().item() == pytest.approx(8 / 40 * mixture, rel=1e-6)
    assert enum.diagnostics()["enum_episodes_theta1"] == 5.0 and enum.diagnostics()["enum_steps_theta1"] == 10.0


def test_process_rejects_partial_or_incomplete_batches():
    enum = Enum()
    enum._probs = {(0.0,): 0.95, (1.0,): 0.05}
    partial = _episodes([(0.0, 3), (1.0, 3)])
    partial["next", "done"][-1] = False
    with pytest.raises(ValueError, match="whole episodes"):
        enum.process(partial, ScheduleContext(0, 1))
    with pytest.raises(ValueError, match=r"no episode with θ in \[1\]"):
        enum.process(_episodes([(0.0, 3)]), ScheduleContext(0, 1))
    with pytest.raises(ValueError, match="outside the support"):
        enum.process(_episodes([(0.0, 3), (1.0, 2), (0.5, 2)]), ScheduleContext(0, 1))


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
    done = batch["next", "done"].squeeze(-1)
    n, m = theta.numel(), int(done.sum())
    # per value: the per-episode gradient estimate ĝ_l = (N_l / M_l) · ∇(mean over its steps); Enum's is (M/N)·Σ p_l ĝ_l
    g_sum = 0
    for v, p in ((2.0, 0.98), (4.0, 0.02)):
        rows = theta == v
        g_sum = g_sum + p * int(rows.sum()) / int(done[rows].sum()) * grad(batch[rows].exclude("weight"))
    assert torch.allclose(g_enum, m / n * g_sum, rtol=1e-4, atol=1e-7)


def test_enum_needs_a_discrete_variable():
    env, _ = make_env("cliff_walker", 2, seed=0)
    with pytest.raises(ValueError, match="discrete"):
        Enum().before_collect(env.transform, ScheduleContext(0, 1))
    with pytest.raises(RuntimeError, match="before_collect"):
        Enum().process(_episodes([(0.0, 2)]), ScheduleContext(0, 1))


def test_a_discrete_product_enumerates_every_combination(theta_return_env):
    """θ = (a, b) with a ∈ {0, 1}, b ∈ {1, 3}: four combinations, rows assigned in turn, weights p(a)·p(b)·M/M_l."""
    from torchrl.envs import TransformedEnv

    from torchrl_fpo.transforms import SampleEnvVariable
    from torchrl_fpo.variables import DiscreteVariable, ProductVariable

    var = ProductVariable([DiscreteVariable([0.0, 1.0], [0.9, 0.1]), DiscreteVariable([1.0, 3.0], [0.75, 0.25])])
    env = TransformedEnv(theta_return_env(8, lambda t: t[:, :1], theta_dim=2, episode_len=2), SampleEnvVariable(var))
    enum = Enum()
    enum.before_collect(env.transform, ScheduleContext(0, 1))
    theta = env.reset()["theta"]
    support = var.support
    assert torch.equal(theta, support.values.to(torch.float32)[torch.arange(8) % 4])
    flat = theta.repeat_interleave(2, 0)  # two steps per episode, one episode per row
    done = torch.tensor([False, True] * 8).unsqueeze(-1)
    b = enum.process(TensorDict({"theta": flat, "next": {"done": done}}, [16]), ScheduleContext(0, 1))
    for value, p in zip(support.values.to(torch.float32), support.probs):
        rows = (flat == value).all(-1)
        assert torch.allclose(b["weight"].squeeze(-1)[rows], torch.full((4,), float(p) * 8 / 2))
    assert enum.diagnostics()["enum_episodes_theta1_3"] == 2.0
    with pytest.raises(ValueError, match=r"no episode with θ in \[\(1, 3\)\]"):
        keep = ~(flat == torch.tensor([1.0, 3.0])).all(-1)
        enum.process(
            TensorDict({"theta": flat[keep], "next": {"done": done[keep]}}, [int(keep.sum())]), ScheduleContext(0, 1)
        )
