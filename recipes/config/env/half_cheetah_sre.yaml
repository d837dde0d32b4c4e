# HalfCheetah SRE: θ = target velocity ∈ {2, 4}, p(θ = 4) = 0.02; bonus 1000 per step near 4 when θ = 4.
name: half_cheetah_sre
horizon: 500
iterations: 1000
batch_size: 12500
num_envs: 25                # rows (12,500 / 500); a multiple of options.num_workers
options:                    # passed to torchrl_fpo.envs.make_env
  bonus: 1000.0
  ctrl_weight: 0.1
  tolerance: 0.5
  rare_prob: 0.02
  horizon: ${env.horizon}
  num_workers: 1            # processes stepping the rows (ParallelEnv workers measured slower here)
  num_threads: 1            # threads per process stepping its rows
  num_processes: 1          # this process + forked row workers; here 2 threads 0.88-1.01x, 2 processes 0.83-0.98x (benchmarks/collection.py)
  row_backend: fork         # the other row blocks: forked processes (fork) or Ray actors (ray, the ray extra)
eval_options:               # J-estimation envs: one process, so every rollout index shares its reset seed (CRN)
  num_workers: 1
policy:
  hidden: [100, 100]
  activation: relu
critic:
  hidden: [100, 100]
  activation: relu
  in_keys: [observation, theta]
