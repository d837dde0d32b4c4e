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
  init_log_std: 0.0
  obs_norm: true
  obs_norm_clip: 10.0
  critic_time: true
env:
  name: half_cheetah
  horizon: 1000
  iterations: 200
  batch_size: 5000
  num_envs: 5
  eval_every: 10
  ucb_fit_max_points: null
  options:
    horizon: 1000
    num_workers: 1
    num_threads: 1
    num_processes: 1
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
  name: naive
  schedule:
    _target_: torchrl_fpo.schedules.NaiveSchedule
    _partial_: true
  processor: null
imports: []
seed: 1
iterations: 200
batch_size: 5000
num_envs: 5
output_dir: /work/main/benchmarks/results/trpo_ablation/half_cheetah/default/seed1
resume: auto
checkpoint_every: 10
progress: false
threads: 1
eval_every: 10
eval:
  rollouts_per_node: null
  max_nodes: 45
  tol: 0.0
final_eval:
  rollouts_per_node: 10
  max_nodes: 45
