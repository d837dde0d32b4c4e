# The standard Ant-v5 task (gymnasium's reward, termination and 1000-step horizon), no environment
# variable (θ is a constant 0): the reference for how fast our TRPO learns, run with method=naive.
name: ant
horizon: 1000
iterations: 200
batch_size: 5000
num_envs: 5                 # rows (5,000 / 1,000)
eval_every: 10              # J (5 rollouts) after every 10th update
options:                    # passed to torchrl_fpo.envs.make_env
  horizon: ${env.horizon}
  num_workers: 1
  num_threads: 1
  num_processes: 1
  row_backend: fork         # the other row blocks: forked processes (fork) or Ray actors (ray, the ray extra)
eval_options:
  num_workers: 1
policy:
  hidden: [100, 100]
  activation: relu
critic:
  hidden: [100, 100]
  activation: relu
  in_keys: [observation, theta]
