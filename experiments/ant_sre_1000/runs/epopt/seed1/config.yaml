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
  name: ant_sre
  horizon: 500
  iterations: 1000
  batch_size: 12500
  num_envs: 25
  ucb_fit_max_points: 200
  ucb_refit_every: 4
  bo_psi_search: grid
  options:
    penalty: 50000.0
    speed_threshold: 2.0
    rare_prob: 0.05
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
  name: epopt
  epsilon: 0.2
  tail: lower
  schedule:
    _target_: torchrl_fpo.schedules.NaiveSchedule
    _partial_: true
  processor:
    _target_: torchrl_fpo.baselines.EPOpt
    epsilon: 0.2
    tail: lower
    warmup: 50
logger:
  backend: csv
imports: []
seed: 1
iterations: 1000
batch_size: 5000
num_envs: 10
output_dir: /work/main/experiments/ant_sre_1000/runs/epopt/seed1
resume: auto
checkpoint_every: 10
policy_every: 0
progress: false
threads: 1
eval_every: 10
eval:
  rollouts_per_node: null
  max_nodes: 45
  tol: 0.0
final_eval:
  rollouts_per_node: null
  max_nodes: 45
