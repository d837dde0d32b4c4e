# FPO-FITBO(A): ψ by BO with FITBO (moment-matched), the GP conditioned on the action fingerprint.
name: fpo_fitbo_a
schedule:
  _target_: torchrl_fpo.schedules.BOSchedule
  _partial_: true
  acquisition: fitbo
  fingerprint: action
  per_dimension: false
  num_restarts: 8
  raw_samples: 256
  seed: ${seed}
  fitbo_samples: 20           # M joint posterior samples
  fitbo_burn_in: 300          # first chain burn-in (the reference's)
  fitbo_warm_burn_in: 10      # later calls continue the chains
  fitbo_max_points: 100       # hyperparameters sampled on the most recent points (bounded cost)
  fitbo_reference_variance: false
  fitbo_likelihood: linearised  # FITBO's linearised likelihood; 'warped': the positive-g model normalised by the orthant probability (fpo_fitbo_*_warped)
processor: null
