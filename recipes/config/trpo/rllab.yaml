# TRPO with rllab's constants, as the paper ran it (Duan et al. 2016's defaults), the cliff walker's setting:
# no observation normalisation, GAE lambda 1, a critic that does not see the time left. One difference from
# rllab: a time-limit end bootstraps from V(s_H) (bootstrap_truncated: true), where rllab appended a zero value
# at every path end (bootstrap_truncated: false gives that).
max_kl: 0.01              # trust region delta
cg_iters: 10
cg_damping: 0.1
backtrack_ratio: 0.8
max_backtracks: 15
gamma: 0.99
lmbda: 1.0                # GAE lambda
bootstrap_truncated: true # a time-limit end bootstraps from V(s_H) (rllab: a zero value)
critic_lr: 0.001
critic_epochs: 5
critic_minibatch: 256
init_log_std: 0.0         # the policy's initial log standard deviation
obs_norm: false           # running observation normalisation (policy and critic)
obs_norm_clip: 10.0
critic_time: false        # the critic reads the fraction of the episode left
