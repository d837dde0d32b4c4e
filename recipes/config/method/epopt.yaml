# EPOpt(ε) (Rajeswaran et al. 2017): θ ~ p(θ); after a 50-iteration warm-up the TRPO step sees only the
# episodes in the ε tail of the batch's returns (advantages on the whole batch, the critic fitted on all).
# ε and the tail are the task's (`tuning` in train.yaml: 0.2, lower; tuning/half_cheetah_sre.yaml: 0.8, upper,
# as the paper ran it).
name: epopt
epsilon: ${tuning.epopt_epsilon}
tail: ${tuning.epopt_tail}
schedule:
  _target_: torchrl_fpo.schedules.NaiveSchedule
  _partial_: true
processor:
  _target_: torchrl_fpo.baselines.EPOpt
  epsilon: ${method.epsilon}
  tail: ${method.tail}
  warmup: 50
