# FPO-UCB(S): ψ by BO with UCB (κ = 2), the GP conditioned on the state fingerprint.
name: fpo_ucb_s
schedule:
  _target_: torchrl_fpo.schedules.BOSchedule
  _partial_: true
  acquisition: ucb
  fingerprint: state
  kappa: 2.0
  per_dimension: false
  refit_every: 1
  ucb_fit_max_points: ${oc.select:env.ucb_fit_max_points,null}  # hyperparameters fit on the most recent points (null: all)
  num_restarts: 8
  raw_samples: 256
  seed: ${seed}
processor: null
