trpo:
  max_kl: 0.01
  cg_iters: 10
  cg_damping: 0.1
  backtrack_ratio: 0.8
  max_backtracks: 15
  gamma: 0.99
  lmbda: 1.0
  bootstrap_truncated: true
  critic_lr: 0.001
  critic_epochs: 5
  critic_minibatch: 256
  init_log_std: 0.0
  obs_norm: false
  obs_norm_clip: 10.0
  critic_time: false
env:
  name: cliff_walker
  horizon: 500
  iterations: 500
  batch_size: 10000
  num_envs: 20
  ucb_fit_max_points: null
  options:
    fall_reward: -5000.0
    horizon: 500
    prior_concentration:
    - 2.0
    - 1.0
    psi_low: 0.1
    psi_high: 5.0
  policy:
    hidden:
    - 5
    - 5
    activation: tanh
  critic:
    hidden:
    - 64
    - 64
    activation: tanh
    in_keys:
    - observation
    - theta
method:
  schedule:
    surrogate:
      _target_: torchrl_fpo.bo.surrogates.UCBSurrogate
      kappa: 2.0
      per_dimension: false
      refit_every: 1
      fit_max_points: null
      output_warp: bilog
    _target_: torchrl_fpo.schedules.BOSchedule
    _partial_: true
    fingerprint: state
    num_restarts: 8
    raw_samples: 256
    psi_search: multistart
    seed: 3
  name: fpo_ucb_s_bilog
  processor: null
logger:
  backend: csv
imports: []
seed: 3
iterations: 500
batch_size: 10000
num_envs: 20
output_dir: /work/main/experiments/cliff_walker_ucb_bilog/runs/fpo_ucb_s_bilog/seed3
resume: auto
checkpoint_every: 10
policy_every: 0
progress: false
threads: 1
eval_every: 1
eval:
  rollouts_per_node: null
  max_nodes: 45
  tol: 0.0
final_eval:
  rollouts_per_node: null
  max_nodes: 45
