# Ant SRE: θ ∈ {0, 1}, p(θ = 1) = 0.05; a fragile episode (θ = 1) ends with −50,000 once v > 2.
name: ant_sre
horizon: 500
iterations: 1000
batch_size: 12500
num_envs: 25                # rows (12,500 / 500); a multiple of options.num_workers
options:                    # passed to torchrl_fpo.envs.make_env
  penalty: 50000.0
  speed_threshold: 2.0
  rare_prob: 0.05
  horizon: ${env.horizon}
  num_workers: 1            # processes stepping the rows (ParallelEnv workers measured slower here)
  num_threads: 1            # threads per process stepping its rows
  num_processes: 1          # this process + forked row workers; here 2 threads 0.78-0.84x, 2 processes 0.71-0.72x (benchmarks/collection.py)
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
