# TRPO with rllab's constants, as the paper ran it (Duan et al. 2016's defaults), the cliff walker's setting
# (with model=rllab: no observation normalisation, a critic that does not see the time left): GAE lambda 1 and
# 5 critic epochs. One difference from rllab: a time-limit end bootstraps from V(s_H) (bootstrap_truncated:
# true), where rllab appended a zero value at every path end (bootstrap_truncated: false gives that).
defaults:
  - trpo
  - _self_
lmbda: 1.0                # GAE lambda
bootstrap_truncated: true # a time-limit end bootstraps from V(s_H) (rllab: a zero value)
critic_epochs: 5
