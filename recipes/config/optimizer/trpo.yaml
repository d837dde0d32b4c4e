# TRPO with the changes that make it learn the MuJoCo tasks faster, chosen by the ablation on the standard
# HalfCheetah-v5 / Ant-v5 tasks only (benchmarks/trpo_ablation.py, benchmarks/results/trpo_ablation_*.md).
_target_: torchrl_fpo.objectives.TRPOLoss
max_kl: 0.01              # trust region delta
cg_iters: 10
cg_damping: 0.1
backtrack_ratio: 0.8
max_backtracks: 15
gamma: 0.99
lmbda: 0.95               # GAE lambda
bootstrap_truncated: false # J is the sum of rewards up to the horizon: nothing after it is bootstrapped
critic_lr: 0.001
critic_epochs: 10
critic_minibatch: 256
