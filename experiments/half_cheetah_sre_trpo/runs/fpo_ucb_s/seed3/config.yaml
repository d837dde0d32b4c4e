trpo:
  max_kl: 0.01
  cg_iters: 10
  cg_damping: 0.1
  backtrack_ratio: 0.8
  max_backtracks: 15
  gamma: 0.99
  lmbda: 0.95
  bootstrap_truncated: false
  critic_lr: 0.001
  critic_epochs: 10
  critic_minibatch: 256
  init_log_std: -1.0
  obs_norm: true
  obs_norm_clip: 10.0
  critic_time: true
env:
  name: half_cheetah_sre
  horizon: 500
  iterations: 1000
  batch_size: 12500
  num_envs: 25
  epopt:
    epsilon: 0.8
    tail: upper
  ucb_fit_max_points: 200
  options:
    bonus: 1000.0
    ctrl_weight: 0.1
    tolerance: 0.5
    rare_prob: 0.02
    horizon: 500
    num_workers: 1
    num_threads: 1
    num_processes: 1
    row_backend: fork
  eval_options:
    num_workers: 1
  policy:
    hidden:
    - 100
    - 100
    activation: relu
  critic:
    hidden:
    - 100
    - 100
    activation: relu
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
      fit_max_points: 200
    _target_: torchrl_fpo.schedules.BOSchedule
    _partial_: true
    fingerprint: state
    num_restarts: 8
    raw_samples: 256
    seed: 3
  name: fpo_ucb_s
  processor: null
logger:
  backend: csv
imports: []
seed: 3
iterations: 1000
batch_size: 5000
num_envs: 10
output_dir: /work/main/experiments/half_cheetah_sre_trpo/runs/fpo_ucb_s/seed3
resume: auto
checkpoint_every: 10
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
