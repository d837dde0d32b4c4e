import pytest
import torch
from torchrl.envs import TransformedEnv

from torchrl_fpo.collectors import EpisodeBatchCollector, whole_episode_mask
from torchrl_fpo.envs import CliffWalkerEnv, make_env
from torchrl_fpo.evaluation import ExpectedReturn
from torchrl_fpo.models import make_actor, make_critic
from torchrl_fpo.objectives import TRPOLoss
from torchrl_fpo.objectives.functional import flatten
from torchrl_fpo.processors import BatchProcessor
from torchrl_fpo.schedules import PsiSchedule, RandomSchedule
from torchrl_fpo.trainer import FPOTrainer
from torchrl_fpo.transforms import SampleEnvVariable
from torchrl_fpo.variables import BetaVariable


def test_whole_episode_mask():
    # row 0: episodes of length 2, 2, 3 (quota 3: the first two start before 3 kept steps... the third starts at 4)
    d = torch.tensor(
        [
            [0, 1, 0, 1, 0, 0, 1, 0],
            [0, 0, 0, 0, 0, 0, 0, 1],
            [0, 0, 1, 0, 0, 0, 0, 0],
        ],
        dtype=torch.bool,
    )
    mask, complete = whole_episode_mask(d, steps_per_row=3)
    expected = torch.tensor(
        [
            [1, 1, 1, 1, 0, 0, 0, 0],  # episodes starting at 0 and 2 (< 3) kept; the one at 4 is not
            [1, 1, 1, 1, 1, 1, 1, 1],  # one long episode
            [1, 1, 1, 0, 0, 0, 0, 0],  # the episode starting at 3 is not wanted
        ],
        dtype=torch.bool,
    )
    assert complete and torch.equal(mask, expected)
    # an unfinished wanted episode: collect more
    mask, complete = whole_episode_mask(torch.tensor([[0, 1, 0, 0]], dtype=torch.bool), steps_per_row=3)
    assert not complete


def _parts(seed=0, rows=4, horizon=60):
    torch.manual_seed(seed)
    env, var = make_env("cliff_walker", rows, seed=seed, horizon=horizon)
    actor, critic = make_actor(env), make_critic(env)
    ev = ExpectedReturn(
        lambda b: CliffWalkerEnv(b, horizon=horizon, seed=1), var, max_steps=horizon, max_nodes=15, seed=3
    )
    return env, var, actor, critic, ev


def test_episode_batches_are_whole_and_sized():
    env, var, actor, _, _ = _parts(rows=4, horizon=60)
    col = EpisodeBatchCollector(env, actor, batch_size=400, horizon=60)
    for _ in range(2):
        b = col.collect()
        done = b["next", "done"].squeeze(-1)
        assert b.ndim == 1 and done[-1]
        assert b.shape[0] >= 400  # whole episodes until each row has its quota of 100 steps
        # contiguous trajectories: step_count restarts after every done and θ is constant within each
        ends = done.nonzero().flatten().tolist()
        start = 0
        for end in ends:
            seg = b[start : end + 1]
            assert torch.equal(seg["step_count"].flatten(), torch.arange(end + 1 - start))
            assert (seg["theta"] == seg["theta"][0]).all()
            start = end + 1
    col.shutdown()
    with pytest.raises(ValueError, match="batch_size"):
        EpisodeBatchCollector(env, actor, batch_size=0, horizon=60)
    with pytest.raises(ValueError, match="chunk_steps"):
        EpisodeBatchCollector(env, actor, batch_size=400, horizon=60, chunk_steps=0)


def _one_batch(chunk_steps):
    env, var, actor, _, _ = _parts(rows=4, horizon=60)
    col = EpisodeBatchCollector(env, actor, batch_size=400, horizon=60, chunk_steps=chunk_steps)
    env.set_seed(3)
    torch.manual_seed(3)
    b = col.collect()
    simulated = col.collector._frames  # frames the TorchRL collector produced for this batch
    col.shutdown()
    return b, simulated


@pytest.mark.parametrize("chunk_steps", [1, 7, 60])
def test_collection_stops_within_a_chunk_of_need(chunk_steps):
    """However the collection is chunked, the batch is the same set of episodes, and little is simulated past it."""
    b, simulated = _one_batch(chunk_steps)
    reference, _ = _one_batch(6)
    assert b.shape == reference.shape
    for key in ("observation", "action", "theta", ("next", "reward"), ("next", "done")):
        assert torch.equal(b[key], reference[key])
    # per row, collection needed exactly up to the end of the last kept episode (the longest row)
    done = b["next", "done"].squeeze(-1)
    lengths = torch.diff(torch.cat([torch.tensor([-1]), done.nonzero().flatten()]))
    assert lengths.sum() == b.shape[0] and (lengths <= 60).all()
    assert simulated % (4 * chunk_steps) == 0 and simulated < 4 * (100 + 60 + chunk_steps)


class Recording(PsiSchedule):
    def __init__(self, variable):
        super().__init__(variable)
        self.proposed, self.observed = [], []

    def propose(self, context):
        psi = torch.tensor([0.5 + context.iteration, 1.0], dtype=torch.float64)
        self.proposed.append((context.iteration, context.evaluation.value, psi))
        return psi

    def observe(self, psi, context, value):
        self.observed.append((psi, context.iteration, value))

    def diagnostics(self):
        return {"calls": float(len(self.observed))}


class Counting(BatchProcessor):
    def __init__(self):
        self.before, self.seen = 0, []

    def before_collect(self, sampler, context):
        self.before += 1
        self.psi_at_collect = sampler.psi.clone()

    def process(self, batch, context):
        assert "advantage" in batch.keys()  # advantages come first
        self.seen.append(batch.shape[0])
        return batch[: batch.shape[0] // 2]


def test_loop_calls_the_schedule_as_specified():
    env, var, actor, critic, ev = _parts()
    sched, proc = Recording(var), Counting()
    rows = []
    tr = FPOTrainer(
        env=env,
        actor=actor,
        loss=TRPOLoss(actor, critic),
        schedule=sched,
        evaluator=ev,
        iterations=3,
        batch_size=240,
        horizon=60,
        processor=proc,
        on_iteration=rows.append,
        progress=False,
    )
    hist = tr.train()
    tr.shutdown()
    assert [p[0] for p in sched.proposed] == [0, 1, 2]  # ψ_{n-1} proposed from π_{n-1}'s context
    # observe(ψ_{n-1}, context_{n-1}, J(π_n)): the value is the next iteration's J
    assert [o[1] for o in sched.observed] == [0, 1, 2]
    assert [o[2] for o in sched.observed] == [h["J"] for h in hist]
    assert [p[1] for p in sched.proposed[1:]] == [h["J"] for h in hist[:-1]]
    assert proc.before == 3 and len(proc.seen) == 3
    assert torch.allclose(proc.psi_at_collect, torch.tensor([2.5, 1.0], dtype=torch.float64))
    assert [h["psi_alpha"] for h in hist] == [0.5, 1.5, 2.5]
    assert hist[-1]["calls"] == 3.0 and rows == hist
    for key in (
        "iteration",
        "env_steps",
        "eval_steps",
        "J",
        "J_error",
        "psi_alpha",
        "psi_beta",
        "kl",
        "step_fraction",
        "wall_s",
    ):
        assert key in hist[0]
    assert hist[1]["env_steps"] > hist[0]["env_steps"] and hist[1]["eval_steps"] > hist[0]["eval_steps"]


def test_batch_terminated_is_the_share_of_episodes_that_fell():
    torch.manual_seed(0)
    # long strides from near the cliffs: many walkers reach one within the 30 steps; a fall costs 1e6, far above the
    # positions' sum, so the falls can be counted from the batch's total reward
    var = BetaVariable((2.0, 1.0))
    env = TransformedEnv(
        CliffWalkerEnv(
            4, horizon=30, fall_reward=-1e6, step_size=0.3, init_low=0.5, init_high=1.0, variable=var, seed=0
        ),
        SampleEnvVariable(var, seed=0),
    )
    actor, critic = make_actor(env), make_critic(env)
    ev = ExpectedReturn(lambda b: CliffWalkerEnv(b, horizon=30, seed=1), var, max_steps=30, max_nodes=15, seed=3)
    tr = FPOTrainer(
        env=env,
        actor=actor,
        loss=TRPOLoss(actor, critic),
        schedule=RandomSchedule(var, seed=0),
        evaluator=ev,
        iterations=2,
        batch_size=240,
        horizon=30,
        progress=False,
    )
    hist = tr.train()
    tr.shutdown()
    for h in hist:
        falls = round(-h["batch_return"] * h["batch_episodes"] / 1e6)
        assert 0 < falls < h["batch_episodes"], (falls, h["batch_episodes"])  # some fell, some did not
        assert h["batch_terminated"] == pytest.approx(falls / h["batch_episodes"])


def test_eval_every_estimates_j_on_schedule_and_the_last_iteration():
    import math

    env, var, actor, critic, ev = _parts()
    sched = Recording(var)
    tr = FPOTrainer(
        env=env,
        actor=actor,
        loss=TRPOLoss(actor, critic),
        schedule=sched,
        evaluator=ev,
        iterations=5,
        batch_size=240,
        horizon=60,
        progress=False,
        eval_every=2,
    )
    hist = tr.train()
    tr.shutdown()
    evaluated = [not math.isnan(h["J"]) for h in hist]
    assert evaluated == [False, True, False, True, True]  # n = 2, 4 and the last, 5
    assert all(math.isnan(h["J_error"]) != e for h, e in zip(hist, evaluated))
    # eval steps grow only with an estimate; observe sees only estimated J, each with the context it came from
    steps = [h["eval_steps"] for h in hist]
    assert 0 < steps[0] < steps[1] == steps[2] < steps[3] < steps[4]  # steps[0]: π_0's estimate only
    assert [o[2] for o in sched.observed] == [h["J"] for h, e in zip(hist, evaluated) if e]
    assert [o[1] for o in sched.observed] == [1, 3, 4]
    # between estimates the context keeps the last one
    assert [p[1] for p in sched.proposed] == [sched.proposed[0][1]] * 2 + [hist[1]["J"]] * 2 + [hist[3]["J"]]


def test_eval_every_must_be_one_for_a_schedule_that_needs_j():
    class NeedsJ(Recording):
        needs_evaluation = True

    env, var, actor, critic, ev = _parts()
    kw = dict(
        env=env,
        actor=actor,
        loss=TRPOLoss(actor, critic),
        evaluator=ev,
        iterations=1,
        batch_size=100,
        horizon=60,
        progress=False,
    )
    with pytest.raises(ValueError, match="eval_every must be 1 with NeedsJ"):
        FPOTrainer(schedule=NeedsJ(var), eval_every=2, **kw)
    FPOTrainer(schedule=NeedsJ(var), eval_every=1, **kw).shutdown()
    from torchrl_fpo.schedules import BOSchedule, NaiveSchedule

    assert BOSchedule.needs_evaluation and not NaiveSchedule.needs_evaluation and not RandomSchedule.needs_evaluation
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="eval_every must be an int >= 1"):
            FPOTrainer(schedule=Recording(var), eval_every=bad, **kw)


def test_a_processor_that_zeroes_weights_freezes_the_policy():
    class ZeroWeights(BatchProcessor):
        def process(self, batch, context):
            batch.set("weight", torch.zeros(batch.shape[0], 1))
            return batch

    env, var, actor, critic, ev = _parts()
    before = flatten([p.detach().clone() for p in actor.parameters()])
    tr = FPOTrainer(
        env=env,
        actor=actor,
        loss=TRPOLoss(actor, critic),
        schedule=RandomSchedule(var),
        evaluator=ev,
        iterations=2,
        batch_size=240,
        horizon=60,
        processor=ZeroWeights(),
        progress=False,
    )
    hist = tr.train()
    tr.shutdown()
    assert torch.equal(flatten([p.detach() for p in actor.parameters()]), before)
    assert all(h["step_fraction"] == 0 for h in hist)


def test_same_seed_same_run():
    def run():
        env, var, actor, critic, ev = _parts(seed=4)
        tr = FPOTrainer(
            env=env,
            actor=actor,
            loss=TRPOLoss(actor, critic),
            schedule=RandomSchedule(var, seed=4),
            evaluator=ev,
            iterations=2,
            batch_size=240,
            horizon=60,
            progress=False,
            seed=4,
        )
        h = tr.train()
        tr.shutdown()
        return [(r["J"], r["kl"], r["env_steps"]) for r in h]

    assert run() == run()


def test_bad_arguments():
    env, var, actor, critic, ev = _parts()
    loss = TRPOLoss(actor, critic)
    kw = dict(
        env=env,
        actor=actor,
        loss=loss,
        schedule=RandomSchedule(var),
        evaluator=ev,
        iterations=1,
        batch_size=100,
        horizon=60,
        progress=False,
    )
    with pytest.raises(ValueError, match="SampleEnvVariable"):
        FPOTrainer(**{**kw, "env": env.base_env})
    with pytest.raises(ValueError, match="iterations"):
        FPOTrainer(**{**kw, "iterations": -1})
    with pytest.raises(ValueError, match="schedule"):
        FPOTrainer(**{**kw, "schedule": "naive"})
    with pytest.raises(ValueError, match="loss"):
        FPOTrainer(**{**kw, "loss": None})


def test_nan_from_the_env_is_an_error_naming_the_key_and_iteration(nan_reward_cliff):
    from torchrl.envs import TransformedEnv

    from torchrl_fpo.transforms import SampleEnvVariable

    torch.manual_seed(0)
    var = BetaVariable((2.0, 1.0))
    env = TransformedEnv(nan_reward_cliff(4, horizon=60, seed=0), SampleEnvVariable(var, seed=0))
    actor, critic = make_actor(env), make_critic(env)
    ev = ExpectedReturn(lambda b: CliffWalkerEnv(b, horizon=60, seed=1), var, max_steps=60, max_nodes=15, seed=3)
    tr = FPOTrainer(
        env=env,
        actor=actor,
        loss=TRPOLoss(actor, critic),
        schedule=RandomSchedule(var),
        evaluator=ev,
        iterations=2,
        batch_size=240,
        horizon=60,
        progress=False,
    )
    with pytest.raises(ValueError, match=r"iteration 1: the training batch has non-finite values in 'next/reward'"):
        tr.train()
    tr.shutdown()
    # in the J-rollouts (the first estimate, of π_0)
    ev_nan = ExpectedReturn(
        lambda b: nan_reward_cliff(b, horizon=60, seed=1, nan_above=0.0), var, max_steps=60, max_nodes=15, seed=3
    )
    env2, _ = make_env("cliff_walker", 4, seed=0, horizon=60)
    tr = FPOTrainer(
        env=env2,
        actor=actor,
        loss=TRPOLoss(actor, critic),
        schedule=RandomSchedule(var),
        evaluator=ev_nan,
        iterations=1,
        batch_size=240,
        horizon=60,
        progress=False,
    )
    with pytest.raises(ValueError, match=r"iteration 0: the J-rollouts has non-finite values in 'next/reward'"):
        tr.train()
    tr.shutdown()
    with pytest.raises(ValueError, match="evaluator must be"):
        FPOTrainer(
            env=env2,
            actor=actor,
            loss=TRPOLoss(actor, critic),
            schedule=RandomSchedule(var),
            evaluator=None,
            iterations=1,
            batch_size=240,
            horizon=60,
            progress=False,
        )


def test_an_actor_for_another_observation_size_is_named():
    env, var, _, critic, ev = _parts()
    from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

    wrong = make_actor(ContinuousActionVecMockEnv())  # reads a 7-D observation, the cliff walker has 1
    with pytest.raises(ValueError, match=r"actor cannot act on this env's observations \{'observation': \(4, 1\)\}"):
        FPOTrainer(
            env=env,
            actor=wrong,
            loss=TRPOLoss(wrong, critic),
            schedule=RandomSchedule(var),
            evaluator=ev,
            iterations=1,
            batch_size=240,
            horizon=60,
            progress=False,
        )


def test_an_actor_writing_a_two_dimensional_action_on_a_one_dimensional_env_is_refused():
    """A Gaussian policy with two action outputs on the cliff walker (one action per row): refused at
    construction, naming both shapes, before anything is collected."""
    from tensordict.nn import TensorDictModule
    from torchrl.modules import NormalParamExtractor, ProbabilisticActor

    env, var, _, critic, ev = _parts()
    net = torch.nn.Sequential(torch.nn.Linear(1, 4), NormalParamExtractor())
    wide = ProbabilisticActor(
        TensorDictModule(net, ["observation"], ["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=torch.distributions.Normal,
        return_log_prob=True,
    )
    with pytest.raises(
        ValueError,
        match=r"actor writes actions of shape \(4, 2\), the env's action spec has shape "
        r"\(4, 1\)",
    ):
        FPOTrainer(
            env=env,
            actor=wide,
            loss=TRPOLoss(wide, critic),
            schedule=RandomSchedule(var),
            evaluator=ev,
            iterations=1,
            batch_size=240,
            horizon=60,
            progress=False,
        )


def _normalised_parts(seed=0, rows=4, horizon=60):
    from torchrl_fpo.normalization import RunningObservationNorm

    torch.manual_seed(seed)
    env, var = make_env("cliff_walker", rows, seed=seed, horizon=horizon)
    norm = RunningObservationNorm(env.observation_spec["observation"].shape[-1])
    actor = make_actor(env, obs_norm=norm)
    critic = make_critic(env, obs_norm=norm, time_horizon=horizon)
    ev = ExpectedReturn(
        lambda b: CliffWalkerEnv(b, horizon=horizon, seed=1), var, max_steps=horizon, max_nodes=15, seed=3
    )
    return env, var, actor, critic, ev, norm


def test_observation_statistics_are_frozen_within_a_batch_and_updated_once_after_it():
    env, var, actor, critic, ev, norm = _normalised_parts()
    loss = TRPOLoss(actor, critic, bootstrap_truncated=False)
    tr = FPOTrainer(
        env=env,
        actor=actor,
        loss=loss,
        schedule=RandomSchedule(var, seed=0),
        evaluator=ev,
        iterations=2,
        batch_size=240,
        horizon=60,
        progress=False,
    )
    assert tr.normalizers == [norm]  # the one instance the actor and critic share
    seen: list = []
    norm.register_forward_hook(lambda m, args, out: seen.append(int(m.count)))
    batches = []

    def marked(name, fn):
        def call(*a, **k):
            seen.append(name)
            out = fn(*a, **k)
            if name == "collect":
                batches.append(out)
            return out

        return call

    tr.collector.collect = marked("collect", tr.collector.collect)
    loss.actor_step = marked("actor_step", loss.actor_step)
    loss.fit_critic = marked("fit_critic", loss.fit_critic)
    tr.evaluator = marked("evaluate", tr.evaluator)

    def phases():  # the statistics' sample counts seen in each phase of the iteration
        out, name = {}, None
        for x in seen:
            if isinstance(x, str):
                name = x
            else:
                out.setdefault(name, set()).add(x)
        seen.clear()
        return out

    tr.start()  # J(π_0): identity statistics
    assert phases() == {"evaluate": {0}}
    tr.step()
    n1 = batches[0].shape[0]
    # collection, the policy step and the critic fit saw the statistics before the batch; the
    # J-rollouts of π_1 saw them with the batch merged in
    assert phases() == {"collect": {0}, "actor_step": {0}, "fit_critic": {0}, "evaluate": {n1}}
    obs = batches[0]["observation"].double()
    assert torch.allclose(norm.mean, obs.mean(0)) and torch.allclose(norm.var, obs.var(0, unbiased=False))
    tr.step()
    n2 = batches[1].shape[0]
    assert phases() == {"collect": {n1}, "actor_step": {n1}, "fit_critic": {n1}, "evaluate": {n1 + n2}}
    # the statistics are part of the saved state (the actor's buffers, inside the loss)
    counts = [v for k, v in tr.loss.state_dict().items() if k.startswith("actor_network.") and k.endswith(".count")]
    assert counts == [torch.tensor(n1 + n2, dtype=torch.float64)]
    tr.shutdown()


def test_the_time_feature_reaches_only_the_critic():
    env, var, actor, critic, ev, norm = _normalised_parts()
    assert "step_count" not in [k if isinstance(k, str) else k[-1] for k in actor.in_keys]
    assert critic.in_keys == ["observation", "theta", "step_count"]
    td = env.fake_tensordict()[0:1].clone()
    td["observation"] = torch.full_like(td["observation"], 0.3)
    values, actions = [], []
    for t in (0, 30, 59):
        td["step_count"] = torch.full_like(td["step_count"], t)
        values.append(critic(td.clone())["state_value"].item())
        actions.append(actor.module[0](td.clone())["loc"].clone())
    assert len(set(values)) == 3  # the critic's value depends on the time left
    assert all(torch.equal(a, actions[0]) for a in actions)  # the policy's does not
    with pytest.raises(ValueError, match="StepCounter"):  # an env that does not count its steps
        make_critic(env, in_keys=["observation"], time_horizon=60, time_key="no_such_key")


class _ThinOptimizer(torch.nn.Module):
    """A user's own policy optimiser, not a TRPOLoss: TorchRL's GAE on the critic, one plain gradient step."""

    metrics_columns = ("surrogate", "grad_norm")

    def __init__(self, actor, critic):
        super().__init__()
        from torchrl.objectives.value import GAE

        self.actor_network, self.critic_network = actor, critic
        self.gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic)
        self.opt = torch.optim.SGD(actor.parameters(), lr=1e-3)

    def compute_advantage(self, td):
        with torch.no_grad():
            self.gae(td)
        return td

    def policy_advantage(self, td):
        return td.get("advantage")

    def action_log_prob(self, td):
        dist = self.actor_network.get_dist(td.select(*self.actor_network.in_keys).copy())
        return dist.log_prob(td.get("action"))

    def update_policy(self, td, generator=None):
        surr = (self.action_log_prob(td).reshape(-1) * self.policy_advantage(td).reshape(-1)).mean()
        self.opt.zero_grad()
        (-surr).backward()
        norm = torch.nn.utils.clip_grad_norm_(self.actor_network.parameters(), 1e9)
        self.opt.step()
        return {"surrogate": float(surr.detach()), "grad_norm": float(norm)}

    def fit_critic(self, td, generator=None):
        return {"loss_critic": 0.0}


def test_the_loop_takes_any_policy_optimiser_and_writes_its_columns():
    env, var, actor, critic, ev = _parts(rows=2, horizon=20)
    opt = _ThinOptimizer(actor, critic)
    before = flatten([p.detach() for p in actor.parameters()]).clone()
    trainer = FPOTrainer(
        env=env,
        actor=actor,
        loss=opt,
        schedule=RandomSchedule(var),
        evaluator=ev,
        iterations=2,
        batch_size=80,
        horizon=20,
        progress=False,
    )
    rows = trainer.train()
    trainer.shutdown()
    assert [c for c in rows[0] if c in ("surrogate", "grad_norm", "kl", "step_fraction")] == ["surrogate", "grad_norm"]
    assert all(r["grad_norm"] > 0 for r in rows)
    assert not torch.equal(before, flatten([p.detach() for p in actor.parameters()]))


def test_the_loop_names_what_a_policy_optimiser_lacks():
    env, var, actor, critic, ev = _parts(rows=2, horizon=20)
    kw = dict(
        env=env, schedule=RandomSchedule(var), evaluator=ev, iterations=1, batch_size=40, horizon=20, progress=False
    )
    with pytest.raises(
        ValueError,
        match=r"loss must be a policy optimiser .*lacks compute_advantage, "
        r"policy_advantage, action_log_prob, update_policy, fit_critic",
    ):
        FPOTrainer(actor=actor, loss=torch.nn.Linear(2, 2), **kw)
    bad = _ThinOptimizer(actor, critic)
    bad.metrics_columns = ["surrogate"]
    with pytest.raises(ValueError, match="metrics_columns must be a tuple"):
        FPOTrainer(actor=actor, loss=bad, **kw)
    with pytest.raises(ValueError, match="loss must optimise actor"):
        FPOTrainer(actor=make_actor(env), loss=TRPOLoss(actor, critic), **kw)
