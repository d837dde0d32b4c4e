# PPO (TorchRL's ClipPPOLoss) with the PPO paper's MuJoCo settings (Schulman et al. 2017, Table 3; also sb3's
# defaults): Adam 3e-4, 10 epochs of 64-step minibatches, clip 0.2, GAE lambda 0.95. The batch is the task's
# (batch_size: whole episodes), the same as TRPO's; the critic is fitted on it as TRPO's is.
_target_: torchrl_fpo.objectives.PPOLoss
clip_epsilon: 0.2
entropy_coeff: 0.0
lr: 0.0003
epochs: 10
minibatch: 64
max_grad_norm: 0.5
target_kl: null           # stop the epochs past 1.5 x this mean KL (null: run them all)
gamma: 0.99
lmbda: 0.95               # GAE lambda
bootstrap_truncated: false # J is the sum of rewards up to the horizon: nothing after it is bootstrapped
normalize_advantage: true
critic_lr: 0.001
critic_epochs: 10
critic_minibatch: 64
