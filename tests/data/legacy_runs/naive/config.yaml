method:
  name: naive
  schedule:
    _target_: torchrl_fpo.schedules.NaiveSchedule
    _partial_: true
  processor: null
imports: []
seed: 0
iterations: 3
batch_size: 200
num_envs: 2
output_dir: /tmp/legacy/naive
resume: auto
checkpoint_every: 1
policy_every: 0
progress: false
threads: 1
eval_every: 1
eval:
  rollouts_per_node: null
  max_nodes: 15
  tol: 0.0
final_eval:
  rollouts_per_node: 2
  max_nodes: 15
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
  horizon: 40
  iterations: 500
  batch_size: 10000
  num_envs: 20
  ucb_fit_max_points: null
  options:
    fall_reward: -5000.0
    horizon: 40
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
logger:
  backend: csv
