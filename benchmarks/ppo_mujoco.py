"""Our PPO against sb3's and tianshou's on the standard MuJoCo tasks, one sweep, one machine, one commit.

    python benchmarks/ppo_mujoco.py --tasks HalfCheetah-v5 Ant-v5 --seeds 0 1 2 --steps 1000000 --jobs 2

Systems, each trained for ``--steps`` env steps, one torch thread, one process per run:
- ``ours``: ``recipes/train.py env=<half_cheetah|ant> method=naive optimizer=ppo`` (``PPOLoss`` on TorchRL's
  ``ClipPPOLoss``, the default ``model`` group: observation normalisation, an initial log-std of −1, a critic that
  sees the time left), the task's batch of whole episodes, in the recipe's own loop (``FPOTrainer``);
- ``sb3``: stable-baselines3's ``PPO`` with rl-zoo's hyperparameters (``hyperparams/ppo.yml``): on
  HalfCheetah its tuned entry (512 steps per update, minibatch 64, 20 epochs, γ 0.98, λ 0.92, lr 2.06e-5, clip
  0.1, 256 × 256 ReLU networks, initial log-std −2), on Ant its MuJoCo defaults (sb3's PPO defaults: 2,048
  steps, minibatch 64, 10 epochs, γ 0.99, λ 0.95, lr 3e-4, clip 0.2, 64 × 64 tanh); ``VecNormalize`` of
  observations and rewards on both;
- ``tianshou``: tianshou's ``PPO`` with the settings of its MuJoCo example (``examples/mujoco/mujoco_ppo.py``:
  64 × 64 tanh networks, orthogonal initialisation with the last policy layer scaled by 0.01, initial log-std
  −0.5, 8 training envs with observation normalisation, 2,048 steps per update, 10 repetitions of minibatch 64,
  lr 3e-4 decayed linearly to 0, return scaling, GAE λ 0.95, clip 0.2, value-loss weight 0.25, gradient norm
  0.5, advantages recomputed each repetition and not normalised).

The evaluation protocol, the timing and the files are ``benchmarks/trpo_mujoco.py``'s: the deterministic policy
(the Gaussian's mean, clipped to the action space) over 10 episodes of the gymnasium env from fixed seeds every
``--eval-every`` steps and at the end, excluded from the wall time; ``<out>/<task>/<system>/seed<k>.json`` per
run, ``<out>.md`` and learning curves ``<out>_<task>.png``.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import torch
import trpo_mujoco as base  # (the shared runner: evaluation, sweep, report)


def sb3_hyperparameters(env_id: str) -> dict:
    """rl-zoo's PPO settings (its hyperparams/ppo.yml: HalfCheetah-v3's tuned entry, Ant-v3's MuJoCo defaults)."""
    if env_id.startswith("HalfCheetah"):
        return dict(
            n_envs=1,
            n_steps=512,
            batch_size=64,
            gamma=0.98,
            learning_rate=2.0633e-05,
            ent_coef=0.000401762,
            clip_range=0.1,
            n_epochs=20,
            gae_lambda=0.92,
            max_grad_norm=0.8,
            vf_coef=0.58096,
            policy_kwargs=dict(
                log_std_init=-2, ortho_init=False, activation_fn="relu", net_arch=dict(pi=[256, 256], vf=[256, 256])
            ),
            normalize=True,
        )
    return dict(
        n_envs=1,
        n_steps=2048,
        batch_size=64,
        gamma=0.99,
        learning_rate=3e-4,
        ent_coef=0.0,
        clip_range=0.2,
        n_epochs=10,
        gae_lambda=0.95,
        max_grad_norm=0.5,
        vf_coef=0.5,
        policy_kwargs={},
        normalize=True,
    )


def train_sb3(env_id: str, seed: int, steps: int, every: int) -> dict:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    hp = sb3_hyperparameters(env_id)
    env = VecNormalize(make_vec_env(env_id, n_envs=hp["n_envs"], seed=seed), gamma=hp["gamma"])
    kwargs = {k: v for k, v in hp.items() if k not in ("n_envs", "normalize", "policy_kwargs")}
    policy_kwargs = dict(hp["policy_kwargs"])
    if policy_kwargs.get("activation_fn") == "relu":
        policy_kwargs["activation_fn"] = torch.nn.ReLU
    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, policy_kwargs=policy_kwargs, **kwargs)
    wall, curve = base.learn_sb3(model, env, env_id, steps, every)
    hp["policy_kwargs"] = {k: str(v) for k, v in hp["policy_kwargs"].items()}
    return {
        "env_steps": int(model.num_timesteps),
        "iterations": int(model.num_timesteps // hp["n_steps"]),
        "wall_s": wall,
        "curve": curve.points,
        "config": hp,
    }


TIANSHOU = dict(
    num_envs=8,
    hidden=[64, 64],
    lr=3e-4,
    gamma=0.99,
    step_per_collect=2048,
    repeat=10,
    batch_size=64,
    vf_coef=0.25,
    ent_coef=0.0,
    gae_lambda=0.95,
    max_grad_norm=0.5,
    eps_clip=0.2,
    init_log_std=-0.5,
)


def train_tianshou(env_id: str, seed: int, steps: int, every: int) -> dict:
    from tianshou.algorithm import PPO
    from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
    from tianshou.algorithm.optim import AdamOptimizerFactory, LRSchedulerFactoryLinear
    from tianshou.data import Collector, CollectStats, VectorReplayBuffer
    from tianshou.env import DummyVectorEnv, VectorEnvNormObs
    from tianshou.trainer import OnPolicyTrainerParams
    from tianshou.utils.net.common import ActorCritic, Net
    from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic
    from torch.distributions import Independent, Normal

    hp = TIANSHOU
    envs = VectorEnvNormObs(DummyVectorEnv([lambda: gym.make(env_id) for _ in range(hp["num_envs"])]))
    envs.seed(seed)
    torch.manual_seed(seed)
    probe = gym.make(env_id)
    obs_shape, act_shape = probe.observation_space.shape, probe.action_space.shape
    actor = ContinuousActorProbabilistic(
        preprocess_net=Net(state_shape=obs_shape, hidden_sizes=hp["hidden"], activation=torch.nn.Tanh),
        action_shape=act_shape,
        unbounded=True,
    )
    critic = ContinuousCritic(
        preprocess_net=Net(state_shape=obs_shape, hidden_sizes=hp["hidden"], activation=torch.nn.Tanh)
    )
    torch.nn.init.constant_(actor.sigma_param, hp["init_log_std"])
    for m in ActorCritic(actor, critic).modules():
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.orthogonal_(m.weight, gain=np.sqrt(2))
            torch.nn.init.zeros_(m.bias)
    for m in actor.mu.modules():  # the last policy layer scaled down: initial actions near 0
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.zeros_(m.bias)
            m.weight.data.copy_(0.01 * m.weight.data)
    epochs = -(-steps // every)  # one evaluation per trainer epoch
    optim = AdamOptimizerFactory(lr=hp["lr"]).with_lr_scheduler_factory(
        LRSchedulerFactoryLinear(
            max_epochs=epochs, epoch_num_steps=every, collection_step_num_env_steps=hp["step_per_collect"]
        )
    )
    policy = ProbabilisticActorPolicy(
        actor=actor,
        dist_fn=lambda ls: Independent(Normal(*ls), 1),
        action_scaling=True,
        action_bound_method="clip",
        action_space=probe.action_space,
    )
    algorithm = PPO(
        policy=policy,
        critic=critic,
        optim=optim,
        eps_clip=hp["eps_clip"],
        value_clip=False,
        advantage_normalization=False,
        recompute_advantage=True,
        vf_coef=hp["vf_coef"],
        ent_coef=hp["ent_coef"],
        max_grad_norm=hp["max_grad_norm"],
        gae_lambda=hp["gae_lambda"],
        gamma=hp["gamma"],
        return_scaling=True,
    )
    collector = Collector[CollectStats](
        algorithm, envs, VectorReplayBuffer(4096, hp["num_envs"]), exploration_noise=True
    )
    curve = base._Curve(env_id, every)

    def act(obs):
        with torch.no_grad():
            x = torch.as_tensor(envs.get_obs_rms().norm(obs[None]), dtype=torch.float32)
            (mu, _), _ = actor(x)
        return mu[0].numpy().astype(np.float64)

    def on_epoch(epoch: int, env_step: int) -> None:  # before each epoch's training: the policy so far
        if env_step > 0:
            curve.maybe(env_step, act)

    params = OnPolicyTrainerParams(
        training_collector=collector,
        test_collector=None,
        max_epochs=epochs,
        epoch_num_steps=every,
        collection_step_num_env_steps=hp["step_per_collect"],
        batch_size=hp["batch_size"],
        update_step_num_repetitions=hp["repeat"],
        training_fn=on_epoch,
        verbose=False,
        show_progress=False,
        test_in_training=False,
    )
    start = time.perf_counter()
    algorithm.run_training(params)
    wall = time.perf_counter() - start - curve.eval_s
    done = int(collector.collect_step)
    if not curve.points or curve.points[-1][0] != done:
        curve.maybe(done, act, final=True)
    envs.close()
    return {
        "env_steps": done,
        "iterations": done // hp["step_per_collect"],
        "wall_s": wall,
        "curve": curve.points,
        "config": dict(hp),
    }


TRAINERS = {
    "ours": lambda *a: base.train_ours(*a, overrides=["optimizer=ppo"]),
    "sb3": train_sb3,
    "tianshou": train_tianshou,
}


if __name__ == "__main__":
    base.main(
        doc=__doc__,
        script="benchmarks/ppo_mujoco.py",
        trainers=TRAINERS,
        needs={"sb3": "stable_baselines3", "tianshou": "tianshou"},
        default_out="ppo_mujoco",
        title="PPO on the standard MuJoCo tasks: ours against sb3 and tianshou",
        peers=("sb3", "tianshou"),
    )
