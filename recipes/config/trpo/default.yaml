# TRPO with the changes that make it learn the MuJoCo tasks faster, chosen by the ablation on the standard
# HalfCheetah-v5 / Ant-v5 tasks only (benchmarks/trpo_ablation.py, benchmarks/results/trpo_ablation_*.md).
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
init_log_std: -1.0        # the policy's initial log standard deviation (std 0.37: at std 1, Ant's control cost
                          # exceeds its healthy reward, and the policy learns to fall; the ablation)
obs_norm: true            # running observation normalisation (policy and critic), updated once per batch
obs_norm_clip: 10.0
critic_time: true         # the critic reads the fraction of the episode left, (H - t) / H
