# FPO: ψ by Bayesian optimisation conditioned on the policy's fingerprint (the paper's Algorithm 1).
# The surrogate group picks the acquisition (surrogate@method.schedule.surrogate=ucb | fitbo), and
# method.schedule.fingerprint the fingerprint (state: FPO(S), action: FPO(A)); the named variants
# fpo_ucb_s, fpo_ucb_a, fpo_fitbo_s, fpo_fitbo_a (and their variants) set both.
defaults:
  - /surrogate@schedule.surrogate: ucb
  - _self_

name: fpo
schedule:
  _target_: torchrl_fpo.schedules.BOSchedule
  _partial_: true
  fingerprint: state
  num_restarts: 8
  raw_samples: 256
  psi_search: ${tuning.bo_psi_search}  # the task's (multistart | grid (1-D ψ) | auto: see BOSchedule)
  seed: ${seed}
processor: null
