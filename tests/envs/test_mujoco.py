"""The MuJoCo SRE tasks on short real rollouts (the paper's appendix: HalfCheetah and Ant SRE)."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_fpo.envs import make_env
from torchrl_fpo.envs.mujoco import AntSRE, HalfCheetahSRE, MujocoTaskEnv, make_mujoco_env
from torchrl_fpo.transforms import SampleEnvVariable


def _rollout(env, theta, steps, seed=0):
    """Fixed θ per row, random actions (some outside the bounds, to exercise the clipping)."""
    g = torch.Generator().manual_seed(seed)
    B = env.batch_size[0]
    td = env.reset(TensorDict({"theta": torch.tensor(theta, dtype=torch.float32).reshape(B, 1)}, [B]))
    out = []
    for _ in range(steps):
        td.set("action", 1.5 * torch.randn(B, env.action_spec.shape[-1], generator=g))
        td = env.step(td)
        out.append(td.copy())
        td = env._step_mdp(td)
    return torch.stack(out, 1)


@pytest.mark.parametrize("task", [HalfCheetahSRE(), AntSRE()])
def test_check_env_specs(task):
    env = MujocoTaskEnv(task, 2, horizon=20, seed=0)
    check_env_specs(env)
    check_env_specs(
        TransformedEnv(
            MujocoTaskEnv(task, 2, horizon=20, seed=0), SampleEnvVariable(task.variable(), psi=[0.5], seed=0)
        )
    )


def test_check_env_specs_two_workers():
    env = TransformedEnv(
        make_mujoco_env(HalfCheetahSRE(), 4, num_workers=2, horizon=20, seed=0),
        SampleEnvVariable(HalfCheetahSRE().variable(), psi=[0.5], seed=0),
    )
    try:
        check_env_specs(env)
        assert env.batch_size == (2, 2)
    finally:
        env.close()


def test_half_cheetah_reward_step_by_step():
    env = MujocoTaskEnv(HalfCheetahSRE(), 2, horizon=100, seed=3)
    td = _rollout(env, [2.0, 4.0], 40)
    v = td["next", "x_velocity"].squeeze(-1).double()
    a = td["action"].double().clamp(-1, 1)  # the executed action
    theta = torch.tensor([[2.0], [4.0]], dtype=torch.float64)
    bonus = 1000.0 * ((theta == 4.0) & ((v - 4.0).abs() < 0.5))
    expected = -(v - theta).abs() - 0.1 * (a**2).sum(-1) + bonus
    assert torch.allclose(td["next", "reward"].squeeze(-1).double(), expected, atol=1e-3)
    assert not td["next", "terminated"].any()  # HalfCheetah never terminates early
    assert (td["theta"] == theta.float().unsqueeze(1)).all()


def test_half_cheetah_bonus_branch():
    # a tolerance wide enough that every θ = 4 step earns the bonus: reward = base + B exactly there
    env = MujocoTaskEnv(HalfCheetahSRE(bonus=1000.0, tolerance=100.0), 2, horizon=50, seed=0)
    td = _rollout(env, [2.0, 4.0], 10)
    v = td["next", "x_velocity"].squeeze(-1).double()
    a = td["action"].double().clamp(-1, 1)
    base = -(v - torch.tensor([[2.0], [4.0]], dtype=torch.float64)).abs() - 0.1 * (a**2).sum(-1)
    r = td["next", "reward"].squeeze(-1).double()
    assert torch.allclose(r[0], base[0], atol=1e-3)
    assert torch.allclose(r[1], base[1] + 1000.0, atol=1e-3)
    # "sre_event" marks exactly the bonus steps
    assert td["next", "sre_event"][1].all() and not td["next", "sre_event"][0].any()
    # and the rule itself on hand-made velocities
    task = HalfCheetahSRE()
    r, term = task.reward(
        np.array([4.0, 4.0, 2.0]),
        np.array([4.3, 4.6, 4.0]),
        np.stack([np.zeros(6), np.zeros(6), np.ones(6)]),
        np.zeros(3),
        np.zeros(3, bool),
    )
    assert r == pytest.approx([1000 - 0.3, -0.6, -2.0 - 0.6]) and not term.any()


def test_ant_matches_gymnasium_when_not_fragile():
    """θ = 0: the env's own reward and termination, step for step (same seed, same actions)."""
    env = MujocoTaskEnv(AntSRE(), 1, horizon=60, seed=5)
    td = _rollout(env, [0.0], 60, seed=1)
    ref = gym.make("Ant-v5").unwrapped
    seed = int(np.random.default_rng(5).integers(0, 2**31 - 1, size=1)[0])
    obs, _ = ref.reset(seed=seed)
    assert np.allclose(td["observation"][0, 0].numpy(), obs, atol=1e-6)
    for t in range(60):
        obs, r, term, _, _ = ref.step(np.clip(td["action"][0, t].double().numpy(), -1, 1))
        assert td["next", "reward"][0, t].item() == pytest.approx(r, rel=1e-5, abs=1e-4)
        assert bool(td["next", "terminated"][0, t]) == term
        if term:
            break


def test_ant_fragile_penalty_and_termination():
    # threshold below any velocity: a fragile (θ = 1) episode ends at its first step with −P
    env = MujocoTaskEnv(AntSRE(penalty=50_000.0, speed_threshold=-1e9), 2, horizon=30, seed=0)
    td = _rollout(env, [0.0, 1.0], 1)
    r = td["next", "reward"].squeeze(-1)
    assert td["next", "terminated"][1, 0] and not td["next", "terminated"][0, 0]
    assert -50_000 - 100 < r[1, 0].item() < -50_000 + 100
    assert td["next", "sre_event"][:, 0].tolist() == [[False], [True]]  # the penalty step
    task = AntSRE()
    r, term = task.reward(
        np.array([1.0, 1.0, 0.0, 0.0]),
        np.array([2.5, 1.5, 9.0, 0.0]),
        np.zeros((4, 8)),
        np.full(4, 3.0),
        np.array([False, False, False, True]),
    )
    assert r.tolist() == [3.0 - 50_000.0, 3.0, 3.0, 3.0] and term.tolist() == [True, False, False, True]
    assert task.event(np.array([1.0, 1.0, 0.0]), np.array([2.5, 1.5, 9.0])).tolist() == [True, False, False]


def test_truncation_partial_reset_and_theta_per_episode():
    env, var = make_env("half_cheetah_sre", 3, seed=0, horizon=5)
    env.transform.set_psi([0.5])
    td = env.rollout(15, break_when_any_done=False)  # three episodes per row, auto-reset between them
    done = td["next", "truncated"].squeeze(-1)
    assert done[:, 4::5].all() and done.sum() == 9
    theta = td["theta"].squeeze(-1)
    for k in range(3):
        seg = theta[:, 5 * k : 5 * (k + 1)]
        assert (seg == seg[:, :1]).all()
    # a partial reset re-initialises only the rows asked for
    base = env.base_env
    before = base._obs.copy()
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False], [False]])}, [3]))
    assert not np.allclose(base._obs[0], before[0]) and np.allclose(base._obs[1:], before[1:])


def test_same_seed_same_rollout():
    a = _rollout(MujocoTaskEnv(HalfCheetahSRE(), 2, horizon=20, seed=7), [2.0, 4.0], 10)
    b = _rollout(MujocoTaskEnv(HalfCheetahSRE(), 2, horizon=20, seed=7), [2.0, 4.0], 10)
    assert torch.equal(a["next", "observation"], b["next", "observation"])


def test_bad_input():
    with pytest.raises(ValueError, match="task"):
        MujocoTaskEnv("HalfCheetah-v5", 2)
    with pytest.raises(ValueError, match="batch_size"):
        MujocoTaskEnv(HalfCheetahSRE(), 0)
    with pytest.raises(ValueError, match="multiple of num_workers"):
        make_mujoco_env(HalfCheetahSRE(), 3, num_workers=2)
    env = MujocoTaskEnv(HalfCheetahSRE(), 2)
    with pytest.raises(ValueError, match="theta must take values"):
        env.reset(TensorDict({"theta": torch.tensor([[3.0], [2.0]])}, [2]))
    with pytest.raises(ValueError, match="rare_prob"):
        AntSRE(rare_prob=0.0)


def test_expected_return_shares_initial_states_across_theta():
    """CRN on MuJoCo: rollout j starts from the same state at every θ; enumeration covers the support."""
    from torchrl_fpo.evaluation import ExpectedReturn
    from torchrl_fpo.models import make_actor

    task = HalfCheetahSRE()
    env = MujocoTaskEnv(task, 1)
    actor = make_actor(env, hidden=(8,), activation="relu")
    est = ExpectedReturn(
        lambda b: MujocoTaskEnv(task, b, horizon=5, seed=0), task.variable(), max_steps=5, rollouts_per_node=3, seed=0
    )
    res = est(actor)
    obs0 = res.rollouts["observation"][:, 0].reshape(2, 3, -1)  # θ = 2 rows, then θ = 4 rows
    assert torch.equal(obs0[0], obs0[1]) and not torch.equal(obs0[0, 0], obs0[0, 1])
    assert torch.equal(res.rollouts["theta"][:, 0].reshape(2, 3), torch.tensor([[2.0] * 3, [4.0] * 3]))
    assert res.num_steps == 6 * 5


class _CountingEnv(MujocoTaskEnv):
    """Counts how the rollouts step it: through TorchRL's ``env.step`` (``_step``) or ``step_arrays`` alone."""

    calls = {"_step": 0, "step_arrays": 0}

    def _step(self, tensordict):
        self.calls["_step"] += 1
        return super()._step(tensordict)

    def step_arrays(self, action):
        self.calls["step_arrays"] += 1
        return super().step_arrays(action)


@pytest.mark.parametrize("deterministic", [False, True])
@pytest.mark.parametrize("task,horizon", [(HalfCheetahSRE(), 40), (AntSRE(), 200)])
def test_lean_rollouts_equal_the_env_step_rollouts(task, horizon, deterministic):
    """ExpectedReturn(lean=True) steps the MuJoCo env through step_arrays and calls the policy's network itself:
    the same estimate and the same rollouts, entry by entry and bit for bit, as env.step at every step (on the
    Ant with a wide sampling policy, rows end at different steps, so the rows already done are in it too)."""
    from torchrl_fpo.evaluation import ExpectedReturn
    from torchrl_fpo.models import make_actor

    torch.manual_seed(0)
    actor = make_actor(MujocoTaskEnv(task, 1), hidden=(8,), activation="relu", init_log_std=1.0)
    results = {}
    for lean in (False, True):
        _CountingEnv.calls.update(_step=0, step_arrays=0)
        est = ExpectedReturn(
            lambda b: _CountingEnv(task, b, horizon=horizon, seed=0),
            task.variable(),
            max_steps=horizon,
            rollouts_per_node=3,
            seed=0,
            deterministic=deterministic,
            lean=lean,
        )
        results[lean] = [est(actor), est(actor)]  # the second estimate reuses the env
        steps = sum(r.rollouts.shape[1] for r in results[lean])
        assert _CountingEnv.calls == (
            {"_step": 0, "step_arrays": steps} if lean else {"_step": steps, "step_arrays": steps}
        )
    for a, b in zip(results[False], results[True]):
        assert (a.value, a.error, a.num_steps) == (b.value, b.error, b.num_steps)
        assert set(a.rollouts.keys(True, True)) == set(b.rollouts.keys(True, True))
        torch.testing.assert_close(a.rollouts, b.rollouts, rtol=0, atol=0)
        assert a.per_node() == b.per_node()
    if isinstance(task, AntSRE) and not deterministic:
        lengths = results[True][0].rollouts["mask"].sum(1)
        assert lengths.min() < lengths.max() < horizon
    with pytest.raises(ValueError, match="lean must be a bool"):
        ExpectedReturn(lambda b: MujocoTaskEnv(task, b), task.variable(), max_steps=5, lean="yes")


def test_threads_give_the_same_rollout():
    a = _rollout(MujocoTaskEnv(AntSRE(), 5, horizon=20, seed=2), [0.0, 1.0, 0.0, 0.0, 1.0], 15)
    b = _rollout(MujocoTaskEnv(AntSRE(), 5, horizon=20, seed=2, num_threads=2), [0.0, 1.0, 0.0, 0.0, 1.0], 15)
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    assert torch.equal(a["next", "reward"], b["next", "reward"])
    with pytest.raises(ValueError, match="num_threads"):
        MujocoTaskEnv(AntSRE(), 2, num_threads=0)


def _row_states(env):
    """Each row's (qpos, qvel, cfrc_ext) where its state lives: the env's data, or the batch stepper's rows."""
    if env.stepper == "batch":  # HalfCheetah's cfrc_ext is not part of any step's outcome
        batch = env._local.direct
        return np.concatenate([batch.batch_qpos, batch.batch_qvel], axis=1)
    return np.stack([np.concatenate([e.data.qpos, e.data.qvel, e.data.cfrc_ext.ravel()]) for e in env.envs])


@pytest.mark.parametrize(
    "task,kwargs",
    [
        (AntSRE(), {}),
        # non-default gymnasium options are read from the env, not assumed
        (
            AntSRE(),
            {
                "ctrl_cost_weight": 0.3,
                "contact_cost_weight": 2e-3,
                "healthy_reward": 0.5,
                "healthy_z_range": (0.3, 0.9),
                "contact_force_range": (-0.5, 0.7),
                "frame_skip": 3,
                "include_cfrc_ext_in_observation": False,
            },
        ),
        (
            AntSRE(),
            {
                "terminate_when_unhealthy": False,
                "main_body": "torso",
                "forward_reward_weight": 0.7,
                "exclude_current_positions_from_observation": False,
                "reset_noise_scale": 0.3,
            },
        ),
        (HalfCheetahSRE(), {}),
        (
            HalfCheetahSRE(),
            {
                "ctrl_cost_weight": 0.3,
                "forward_reward_weight": 2.0,
                "frame_skip": 4,
                "exclude_current_positions_from_observation": False,
            },
        ),
    ],
)
def test_direct_and_batch_steppers_equal_gymnasium_step_bit_for_bit(task, kwargs):
    """The direct stepper (and, on HalfCheetah, the batch stepper) against each env's own gymnasium
    ``step``: same seeds, same actions, over episodes that end early (Ant's unhealthy and fragile
    terminations) and are reset; with threads and row processes too."""
    make = lambda **kw: TransformedEnv(  # noqa: E731
        MujocoTaskEnv(task, 4, horizon=40, seed=11, env_kwargs=kwargs, **kw),
        SampleEnvVariable(task.variable(), psi=[0.5], seed=3),
    )
    envs = [
        make(stepper="gymnasium"),
        make(stepper="direct"),
        make(stepper="direct", num_threads=2),
        make(stepper="gymnasium", num_processes=2),
        make(stepper="direct", num_processes=3, num_threads=2),
    ]
    names = ["gymnasium", "direct", "direct", "gymnasium", "direct"]
    if isinstance(task, HalfCheetahSRE):
        envs += [
            make(stepper="batch"),
            make(stepper="batch", num_threads=2),
            make(stepper="batch", num_processes=2, num_threads=2),
        ]
        names += ["batch"] * 3
    assert [e.base_env.stepper for e in envs] == names
    outs = []
    for env in envs:
        torch.manual_seed(0)
        outs.append(
            env.rollout(
                120,
                lambda td: td.set("action", 1.5 * torch.randn(4, env.action_spec.shape[-1])),
                break_when_any_done=False,
            )
        )
    ref, ends = outs[0], outs[0]["next", "done"].sum().item()
    assert ends >= 12  # every row truncated at 40 at least, some earlier
    if isinstance(task, AntSRE):  # early ends: unhealthy (where it terminates) or fragile (θ = 1)
        assert (ref["next", "terminated"] & (ref["next", "step_count"] < 40)).any()
    for out in outs[1:]:
        for key in (
            ("next", "observation"),
            ("next", "reward"),
            ("next", "terminated"),
            ("next", "truncated"),
            ("next", "x_velocity"),
            "theta",
        ):
            assert torch.equal(out[key], ref[key]), key
    assert np.array_equal(_row_states(envs[0].base_env), _row_states(envs[1].base_env))
    assert np.array_equal(_row_states(envs[0].base_env), _row_states(envs[2].base_env))
    for k, env in enumerate(envs[5:]):  # the batch's rows hold the same states as the gymnasium envs' data
        mine = _row_states(env.base_env)
        assert np.array_equal(_row_states(envs[0].base_env)[: len(mine), : mine.shape[1]], mine), k
    for env in envs:
        env.close()


def test_stepper_choice_and_bad_input():
    assert MujocoTaskEnv(AntSRE(), 1).stepper == "direct"
    assert MujocoTaskEnv(HalfCheetahSRE(), 1).stepper == "batch"
    assert MujocoTaskEnv(HalfCheetahSRE(), 1, stepper="batch").stepper == "batch"
    assert MujocoTaskEnv(HalfCheetahSRE(), 1, stepper="direct").stepper == "direct"
    with pytest.raises(ValueError, match="stepper='batch' supports \\['HalfCheetahEnv'\\]"):
        MujocoTaskEnv(AntSRE(), 1, stepper="batch")  # Ant's observation needs mj_rnePostConstraint
    assert MujocoTaskEnv(AntSRE(), 1, stepper="gymnasium").stepper == "gymnasium"
    assert MujocoTaskEnv(AntSRE(), 1, env_kwargs={"render_mode": "rgb_array"}).stepper == "gymnasium"
    with pytest.raises(ValueError, match="stepper='direct' supports"):
        MujocoTaskEnv(AntSRE(), 1, stepper="direct", env_kwargs={"render_mode": "rgb_array"})
    with pytest.raises(ValueError, match="stepper must be"):
        MujocoTaskEnv(AntSRE(), 1, stepper="fast")
    with pytest.raises(ValueError, match="quota must be a positive int or None"):
        MujocoTaskEnv(AntSRE(), 1).set_episode_quota(0)
    with pytest.raises(ValueError, match="num_processes must be an int in"):
        MujocoTaskEnv(AntSRE(), 2, num_processes=3)
    with pytest.raises(ValueError, match="num_processes must be an int in"):
        MujocoTaskEnv(AntSRE(), 2, num_processes=True)
    with pytest.raises(ValueError, match=r"num_processes must be an int in \[1, 2\] \(the rows of each of the 2"):
        make_mujoco_env(AntSRE(), 4, num_workers=2, num_processes=3)


def test_a_failed_step_leaves_no_worker_a_reply_behind():
    """The parent's own block fails after the workers' blocks were stepped: every reply is still read,
    so the next steps equal a one-process env given the same partial step."""
    env = MujocoTaskEnv(HalfCheetahSRE(), 6, horizon=50, seed=4, num_processes=3)
    ref = MujocoTaskEnv(HalfCheetahSRE(), 6, horizon=50, seed=4)
    g = torch.Generator().manual_seed(0)
    act = lambda: torch.rand(6, 6, generator=g) * 2 - 1  # noqa: E731
    td, tr = env.reset(), ref.reset()
    a = act()
    env.step(td.set("action", a)), ref.step(tr.set("action", a))

    def fail(*args):
        raise RuntimeError("boom")

    own_step, env._local.step = env._local.step, fail
    a = act()
    with pytest.raises(RuntimeError, match="boom"):
        env.step(td.set("action", a))
    env._local.step = own_step
    assert not any(w.pending for w in env._workers)
    ref._local.step(np.arange(2, 6), a.double().numpy())  # the same partial step: rows 2..5 only
    for _ in range(3):
        a = act()
        out, expected = env.step(td.set("action", a))["next"], ref.step(tr.set("action", a))["next"]
        assert torch.equal(out["observation"], expected["observation"])
        assert torch.equal(out["reward"], expected["reward"])
    env.close()


def test_worker_processes_stop_on_close_and_report_errors():
    env = MujocoTaskEnv(HalfCheetahSRE(), 4, horizon=5, num_processes=2)
    assert len(env.envs) == 2 and env.num_processes == 2
    (worker,) = env._workers
    td = env.reset()
    env.step(td.set("action", torch.zeros(4, 6)))
    worker.send("step", "not rows")  # a command the worker cannot run: its traceback comes back
    with pytest.raises(RuntimeError, match="worker process \\(rows 2..3\\) failed"):
        worker.wait()
    with pytest.raises(RuntimeError, match="before its last reply was read"):
        worker.send("step", "not rows") or worker.send("step", "again")
    env.close()  # drains the unread error report, then stops the worker the normal way
    assert not worker.proc.is_alive() and worker.proc.exitcode == 0


@pytest.mark.parametrize("stepper", ["direct", "batch", "gymnasium"])
def test_a_row_stepped_past_its_end_is_frozen(stepper):
    env = MujocoTaskEnv(HalfCheetahSRE(), 2, horizon=3, seed=0, stepper=stepper)
    td = env.reset()
    for _ in range(3):
        td = env.step(td.set("action", torch.ones(2, 6)))["next"].set("action", torch.ones(2, 6))
    assert td["truncated"].all() and env.simulated_steps == 6
    state = _row_states(env)
    nxt = env.step(td.clone())["next"]  # no reset: nothing is simulated, the outputs repeat
    assert env.simulated_steps == 6 and np.array_equal(_row_states(env), state)
    assert torch.equal(nxt["observation"], td["observation"]) and (nxt["reward"] == 0).all()
    assert nxt["truncated"].all() and nxt["done"].all() and torch.equal(nxt["step_count"], td["step_count"])
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False]])}, [2]))
    env.step(td.clone())
    assert env.simulated_steps == 7  # the reset row runs again, the other stays frozen


def test_rows_the_quota_froze_restart_once_it_is_lifted():
    env = MujocoTaskEnv(HalfCheetahSRE(), 2, horizon=3, seed=0)
    env.set_episode_quota(1)
    td = env.reset()
    for _ in range(6):
        td = env.step_and_maybe_reset(td.set("action", torch.zeros(2, 6)))[1]
    assert env.simulated_steps == 6 and env._frozen.all()  # one episode of 3 steps per row, then frozen
    env.set_episode_quota(None)
    out, td = env.step_and_maybe_reset(td.set("action", torch.zeros(2, 6)))
    assert out["next", "truncated"].all() and env.simulated_steps == 6  # reported done, not simulated
    for _ in range(3):
        td = env.step_and_maybe_reset(td.set("action", torch.zeros(2, 6)))[1]
    assert env.simulated_steps == 12 and not env._frozen.any()


def test_episode_quota_freezes_rows_past_it():
    env = MujocoTaskEnv(AntSRE(), 2, horizon=4, seed=0)
    env.set_episode_quota(6)
    td = env.reset()
    a = torch.zeros(2, 8)
    for t in range(12):
        out = env.step_and_maybe_reset(td.set("action", a))[1]
        td = out
    # episodes start at 0 and 4 (< 6) and run to 8; the reset at 8 starts nothing: 8 simulated steps per row
    assert env.simulated_steps == 16
    env.set_episode_quota(None)
    env.step_and_maybe_reset(td.set("action", a))
    assert env.simulated_steps == 16  # still frozen: only a reset unfreezes
    env.reset()
    env.step(env.reset().set("action", a))
    assert env.simulated_steps == 18


@pytest.mark.parametrize("workers", [1, 2])
def test_episode_batches_unchanged_by_the_quota_and_cheaper(workers, monkeypatch):
    """The kept batch with the quota (frozen rows) equals the batch without it; the physics is that of the
    kept steps only, in the next batch too (the rows the quota froze are reset). Ant under a random
    initial policy: its episodes end early (unhealthy or fragile), at different times (asserted)."""
    from torchrl_fpo.collectors import EpisodeBatchCollector
    from torchrl_fpo.models import make_actor

    def collect(use_quota):
        task = AntSRE()
        env = TransformedEnv(
            make_mujoco_env(task, 4, num_workers=workers, horizon=30, seed=1, num_processes=2 if workers == 1 else 1),
            SampleEnvVariable(task.variable(), psi=[0.3], seed=2),
        )
        torch.manual_seed(0)
        actor = make_actor(env, hidden=(8,), activation="relu")
        col = EpisodeBatchCollector(env, actor, batch_size=4 * 30, horizon=30, chunk_steps=10)
        if not use_quota:
            col._quota_env = None
        base = env.base_env
        sim = lambda: base.simulated_steps if workers == 1 else sum(base.simulated_steps)  # noqa: E731
        first = col.collect()
        sims = [sim()]
        second = col.collect()
        sims.append(sim() - sims[0])
        col.shutdown()
        if not env.is_closed:
            env.close()
        return first, second, sims

    first_q, second_q, sims_q = collect(True)
    first, _, sims = collect(False)
    for key in ("observation", "action", ("next", "reward"), ("next", "done"), "theta"):
        assert torch.equal(first_q[key], first[key]), key
    assert first[("next", "terminated")].any()
    assert sims_q[0] == first_q.shape[0] < sims[0]  # exactly the kept steps were simulated
    assert sims_q[1] == second_q.shape[0]  # and in the next batch, after the frozen rows were reset


def test_row_workers_end_when_their_process_is_killed():
    """A forked row worker must not outlive the process that owns it, even one killed by SIGKILL."""
    import os
    import signal
    import subprocess
    import sys
    import time

    code = (
        "import time\nfrom torchrl_fpo.envs.mujoco import MujocoTaskEnv, HalfCheetahSRE\n"
        "env = MujocoTaskEnv(HalfCheetahSRE(), 4, num_processes=3)\n"
        "print(' '.join(str(w.proc.pid) for w in env._workers), flush=True)\ntime.sleep(120)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2
    proc.send_signal(signal.SIGKILL)
    proc.wait()

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[1].split()[0] != "Z"  # a zombie has ended

    deadline = time.monotonic() + 20
    while any(alive(p) for p in pids):
        assert time.monotonic() < deadline, "a row worker outlived its process"
        time.sleep(0.05)


def test_state_dict_restores_the_row_seeds():
    env = MujocoTaskEnv(HalfCheetahSRE(), 3, seed=5)
    env.reset()
    state = env.state_dict()
    a = env.reset()["observation"]
    other = MujocoTaskEnv(HalfCheetahSRE(), 3, seed=123)
    other.load_state_dict(state)
    assert torch.equal(other.reset()["observation"], a)
    assert other.simulated_steps == env.simulated_steps
    with pytest.raises(ValueError, match="state must hold"):
        other.set_extra_state({"rng": state["_extra_state"]["rng"]})
    env.close()
    other.close()


@pytest.mark.parametrize("env_id", ["HalfCheetah-v5", "Ant-v5"])
def test_standard_task_is_gymnasiums_own_reward_and_termination(env_id):
    from torchrl_fpo.envs.mujoco import StandardTask

    env = MujocoTaskEnv(StandardTask(env_id), 1, horizon=80, seed=5)
    td = _rollout(env, [0.0], 80, seed=1)
    ref = gym.make(env_id).unwrapped
    seed = int(np.random.default_rng(5).integers(0, 2**31 - 1, size=1)[0])
    obs, _ = ref.reset(seed=seed)
    assert np.allclose(td["observation"][0, 0].numpy(), obs, atol=1e-6)
    for t in range(80):
        obs, r, term, _, _ = ref.step(np.clip(td["action"][0, t].double().numpy(), -1, 1))
        assert td["next", "reward"][0, t].item() == pytest.approx(r, rel=1e-5, abs=1e-4)
        assert bool(td["next", "terminated"][0, t]) == term
        if term:
            break
    check_env_specs(env)


def _reference_rows(env_id, targets, theta, seeds, actions, scale):
    """Each row alone: a gymnasium env with its model fields set by hand, reset with the row's seed and
    stepped with the row's actions; returns the observations ``[rows, steps, obs_dim]``."""
    import mujoco

    out = []
    for row, seed in enumerate(seeds):
        ref = gym.make(env_id).unwrapped
        for k, target in enumerate(targets):
            field, name, *component = target.split(":")
            kind = {"body": mujoco.mjtObj.mjOBJ_BODY, "geom": mujoco.mjtObj.mjOBJ_GEOM}[field.split("_")[0]]
            index = (mujoco.mj_name2id(ref.model, kind, name), *map(int, component))
            values = getattr(ref.model, field)
            v = float(np.float32(theta[row][k]))  # θ travels as float32
            values[index] = values[index] * v if scale else v
        mujoco.mj_setConst(ref.model, ref.data)
        ref.reset(seed=int(seed))
        obs = []
        for a in actions[row]:
            o, *_ = ref.step(np.clip(a, -1, 1))
            obs.append(o)
        out.append(np.stack(obs))
    return np.stack(out)


@pytest.mark.parametrize(
    "env_id,stepper,processes",
    [
        ("HalfCheetah-v5", "direct", 1),
        ("HalfCheetah-v5", "direct", 2),
        ("HalfCheetah-v5", "batch", 1),
        ("HalfCheetah-v5", "batch", 2),
        ("Hopper-v5", "gymnasium", 2),
    ],
)
def test_model_fields_per_row_equal_a_model_changed_by_hand(env_id, stepper, processes):
    """θ = (torso mass factor, foot friction) per row, in this process and in a row worker: each row steps
    exactly like a gymnasium env whose model was changed by hand (same seed, same actions)."""
    from torchrl_fpo.envs.tasks import ModelFieldTask
    from torchrl_fpo.variables import BetaVariable, DiscreteVariable, ProductVariable

    foot = "ffoot" if env_id.startswith("Half") else "foot_geom"
    targets = ("body_mass:torso", f"geom_friction:{foot}:0")
    var = ProductVariable([BetaVariable((2.0, 2.0)), DiscreteVariable([1.0, 0.05], [0.9, 0.1])], names=["m", "mu"])
    task = ModelFieldTask(env_id, var, targets, scale=True)  # θ: factors of the nominal mass and friction
    env = MujocoTaskEnv(task, 4, horizon=30, seed=7, stepper=stepper, num_processes=processes)
    assert env.stepper == stepper and env.observation_spec["theta"].shape == (4, 2)
    theta = [[0.3, 1.0], [0.9, 0.05], [0.5, 1.0], [0.7, 0.05]]
    seeds = np.random.default_rng(7).integers(0, 2**31 - 1, size=4)
    g = torch.Generator().manual_seed(0)
    actions = 1.2 * torch.randn(4, 25, env.action_spec.shape[-1], generator=g)
    td = env.reset(TensorDict({"theta": torch.tensor(theta)}, [4]))
    obs = []
    for t in range(25):
        td = env.step(td.set("action", actions[:, t]))
        obs.append(td["next", "observation"].numpy())
        if td["next", "done"].any():  # Hopper falls (unhealthy): compare up to there
            break
        td = env._step_mdp(td)
    steps = len(obs)
    ref = _reference_rows(env_id, targets, theta, seeds, actions[:, :steps].double().numpy(), scale=True)
    assert np.array_equal(np.stack(obs, 1), ref.astype(np.float32))
    nominal = float(gym.make(env_id).unwrapped.model.body("torso").mass[0])
    assert [float(e.model.body("torso").mass[0]) for e in env.envs] == pytest.approx(
        [nominal * t[0] for t in theta[: len(env.envs)]]
    )
    plain = _reference_rows(env_id, (), [[]] * 4, seeds, actions[:, :steps].double().numpy(), scale=True)
    assert not np.allclose(plain, ref, atol=1e-3)  # the fields changed the physics
    env.close()


def test_a_discrete_theta_reaches_the_model_as_its_float64_support_value():
    """θ travels as float32 (0.2 arrives as 0.2000000030): the model field gets the variable's own 0.2, and a part of
    a product variable likewise, beside a continuous part widened as it is."""
    from torchrl_fpo.envs.tasks import ModelFieldTask
    from torchrl_fpo.variables import BetaVariable, DiscreteVariable, ProductVariable

    icy = DiscreteVariable([1.0, 0.2], [0.9, 0.1])
    env = MujocoTaskEnv(ModelFieldTask("Hopper-v5", icy, ("geom_friction:floor:0",)), 2, horizon=10, seed=0)
    env.reset(TensorDict({"theta": torch.tensor([[0.2], [1.0]])}, [2]))
    assert [float(e.model.geom("floor").friction[0]) for e in env.envs] == [0.2, 1.0]  # exactly, not 0.2000000030
    env.close()
    both = ProductVariable([icy, BetaVariable((2.0, 2.0))])
    assert both.exact_theta(torch.tensor([[0.2, 0.3]])).tolist() == [[0.2, float(torch.tensor(0.3))]]


def test_model_field_task_scale_and_bad_input():
    from torchrl_fpo.envs.tasks import ModelFieldTask
    from torchrl_fpo.variables import BetaVariable

    task = ModelFieldTask("HalfCheetah-v5", BetaVariable((2.0, 2.0)), ("body_mass:torso",), scale=True)
    env = MujocoTaskEnv(task, 2, horizon=10, seed=0)
    nominal = float(env.envs[0].model.body("torso").mass[0])
    env.reset(TensorDict({"theta": torch.tensor([[0.5], [0.25]])}, [2]))
    env.reset(TensorDict({"theta": torch.tensor([[0.5], [0.75]])}, [2]))  # a factor of the nominal, not compounded
    assert [float(e.model.body("torso").mass[0]) for e in env.envs] == pytest.approx([0.5 * nominal, 0.75 * nominal])
    with pytest.raises(ValueError, match="must lie in"):
        env.reset(TensorDict({"theta": torch.tensor([[0.5], [1.5]])}, [2]))
    env.close()
    with pytest.raises(ValueError, match="one field per entry"):
        ModelFieldTask("Hopper-v5", BetaVariable(), ("body_mass:torso", "body_mass:foot"))
    with pytest.raises(ValueError, match="theta must be an EnvVariable"):
        ModelFieldTask("Hopper-v5", None, ("body_mass:torso",))
    with pytest.raises(ValueError, match="opt.timestep"):
        ModelFieldTask("Hopper-v5", BetaVariable(), ("opt.timestep",))
    with pytest.raises(ValueError, match="no body named 'tail'"):
        MujocoTaskEnv(ModelFieldTask("Hopper-v5", BetaVariable(), ("body_mass:tail",)), 1).reset()


def test_compile_warnings_become_python_warnings_and_leave_no_log_file(tmp_path, monkeypatch):
    """A deprecated attribute in the model's XML: one Python RuntimeWarning per message, no MUJOCO_LOG.TXT in
    the working directory, and the MuJoCo warning handler in place before is back afterwards."""
    import re
    from pathlib import Path

    import mujoco

    asset = Path(gym.__file__).parent / "envs" / "mujoco" / "assets" / "half_cheetah.xml"
    xml = re.sub(r"\s*settotalmass=\"[^\"]*\"", "", asset.read_text())
    xml = xml.replace("<compiler ", '<compiler settotalmass="14" ', 1)
    assert 'settotalmass="14"' in xml
    (tmp_path / "cheetah.xml").write_text(xml)
    monkeypatch.chdir(tmp_path)
    seen = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(seen.append)
    try:
        with pytest.warns(RuntimeWarning, match="MuJoCo, building HalfCheetah-v5: .*settotalmass") as record:
            env = MujocoTaskEnv(HalfCheetahSRE(), 3, env_kwargs={"xml_file": str(tmp_path / "cheetah.xml")})
        assert sum("settotalmass" in str(w.message) for w in record) == 1  # three models, one warning
        assert seen == [] and not (tmp_path / "MUJOCO_LOG.TXT").exists()
        assert mujoco.get_mju_user_warning() == seen.append
        # after construction, a compile warning reaches the handler that was there
        mujoco.MjModel.from_xml_string(
            '<mujoco><compiler settotalmass="1"/><worldbody><body><joint/>'
            '<geom size="0.1"/></body></worldbody></mujoco>'
        )
        assert len(seen) == 1 and "settotalmass" in seen[0]
        env.close()
    finally:
        mujoco.set_mju_user_warning(previous)
