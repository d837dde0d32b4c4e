"""The MuJoCo SRE tasks on short real rollouts (SPEC §3.2, §3.3)."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_fpo.envs import make_env
from torchrl_fpo.envs.mujoco import AntSRE, HalfCheetahSRE, MujocoSREEnv, make_mujoco_env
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
    env = MujocoSREEnv(task, 2, horizon=20, seed=0)
    check_env_specs(env)
    check_env_specs(TransformedEnv(MujocoSREEnv(task, 2, horizon=20, seed=0),
                                   SampleEnvVariable(task.variable(), psi=[0.5], seed=0)))


def test_check_env_specs_two_workers():
    env = TransformedEnv(make_mujoco_env(HalfCheetahSRE(), 4, num_workers=2, horizon=20, seed=0),
                         SampleEnvVariable(HalfCheetahSRE().variable(), psi=[0.5], seed=0))
    try:
        check_env_specs(env)
        assert env.batch_size == (2, 2)
    finally:
        env.close()


def test_half_cheetah_reward_step_by_step():
    env = MujocoSREEnv(HalfCheetahSRE(), 2, horizon=100, seed=3)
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
    env = MujocoSREEnv(HalfCheetahSRE(bonus=1000.0, tolerance=100.0), 2, horizon=50, seed=0)
    td = _rollout(env, [2.0, 4.0], 10)
    v = td["next", "x_velocity"].squeeze(-1).double()
    a = td["action"].double().clamp(-1, 1)
    base = -(v - torch.tensor([[2.0], [4.0]], dtype=torch.float64)).abs() - 0.1 * (a**2).sum(-1)
    r = td["next", "reward"].squeeze(-1).double()
    assert torch.allclose(r[0], base[0], atol=1e-3)
    assert torch.allclose(r[1], base[1] + 1000.0, atol=1e-3)
    # and the rule itself on hand-made velocities
    task = HalfCheetahSRE()
    assert task.reward(4.0, {"x_velocity": 4.3}, np.zeros(6), 0.0, False)[0] == pytest.approx(1000 - 0.3)
    assert task.reward(4.0, {"x_velocity": 4.6}, np.zeros(6), 0.0, False)[0] == pytest.approx(-0.6)
    assert task.reward(2.0, {"x_velocity": 4.0}, np.ones(6), 0.0, False)[0] == pytest.approx(-2.0 - 0.6)


def test_ant_matches_gymnasium_when_not_fragile():
    """θ = 0: the env's own reward and termination, step for step (same seed, same actions)."""
    env = MujocoSREEnv(AntSRE(), 1, horizon=60, seed=5)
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
    env = MujocoSREEnv(AntSRE(penalty=50_000.0, speed_threshold=-1e9), 2, horizon=30, seed=0)
    td = _rollout(env, [0.0, 1.0], 1)
    r = td["next", "reward"].squeeze(-1)
    assert td["next", "terminated"][1, 0] and not td["next", "terminated"][0, 0]
    assert -50_000 - 100 < r[1, 0].item() < -50_000 + 100
    task = AntSRE()
    assert task.reward(1.0, {"x_velocity": 2.5}, None, 3.0, False) == (3.0 - 50_000.0, True)
    assert task.reward(1.0, {"x_velocity": 1.5}, None, 3.0, False) == (3.0, False)
    assert task.reward(0.0, {"x_velocity": 9.0}, None, 3.0, False) == (3.0, False)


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
    a = _rollout(MujocoSREEnv(HalfCheetahSRE(), 2, horizon=20, seed=7), [2.0, 4.0], 10)
    b = _rollout(MujocoSREEnv(HalfCheetahSRE(), 2, horizon=20, seed=7), [2.0, 4.0], 10)
    assert torch.equal(a["next", "observation"], b["next", "observation"])


def test_bad_input():
    with pytest.raises(ValueError, match="task"):
        MujocoSREEnv("HalfCheetah-v5", 2)
    with pytest.raises(ValueError, match="batch_size"):
        MujocoSREEnv(HalfCheetahSRE(), 0)
    with pytest.raises(ValueError, match="multiple of num_workers"):
        make_mujoco_env(HalfCheetahSRE(), 3, num_workers=2)
    env = MujocoSREEnv(HalfCheetahSRE(), 2)
    with pytest.raises(ValueError, match="theta must take values"):
        env.reset(TensorDict({"theta": torch.tensor([[3.0], [2.0]])}, [2]))
    with pytest.raises(ValueError, match="rare_prob"):
        AntSRE(rare_prob=0.0)


def test_expected_return_shares_initial_states_across_theta():
    """CRN on MuJoCo: rollout j starts from the same state at every θ; enumeration covers the support."""
    from torchrl_fpo.evaluation import ExpectedReturn
    from torchrl_fpo.models import make_actor

    task = HalfCheetahSRE()
    env = MujocoSREEnv(task, 1)
    actor = make_actor(env, hidden=(8,), activation="relu")
    est = ExpectedReturn(lambda b: MujocoSREEnv(task, b, horizon=5, seed=0), task.variable(), max_steps=5,
                         rollouts_per_node=3, seed=0)
    res = est(actor)
    obs0 = res.rollouts["observation"][:, 0].reshape(2, 3, -1)  # θ = 2 rows, then θ = 4 rows
    assert torch.equal(obs0[0], obs0[1]) and not torch.equal(obs0[0, 0], obs0[0, 1])
    assert torch.equal(res.rollouts["theta"][:, 0].reshape(2, 3), torch.tensor([[2.0] * 3, [4.0] * 3]))
    assert res.num_steps == 6 * 5


def test_threads_give_the_same_rollout():
    a = _rollout(MujocoSREEnv(AntSRE(), 5, horizon=20, seed=2), [0.0, 1.0, 0.0, 0.0, 1.0], 15)
    b = _rollout(MujocoSREEnv(AntSRE(), 5, horizon=20, seed=2, num_threads=2), [0.0, 1.0, 0.0, 0.0, 1.0], 15)
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    assert torch.equal(a["next", "reward"], b["next", "reward"])
    with pytest.raises(ValueError, match="num_threads"):
        MujocoSREEnv(AntSRE(), 2, num_threads=0)
