# The FPO training recipe: python recipes/train.py env=cliff_walker method=naive seed=0
defaults:
  - _self_                        # first: a config group's own values (method.name) win over the fallbacks below
  - optimizer: trpo               # the policy optimiser: trpo, trpo_rllab (the paper's; the cliff walker's), ppo
  - model: default                # how the policy and critic are built; model=rllab: the paper's (the cliff walker's)
  - env: cliff_walker
  - optional tuning: ${env}        # the task's own settings of the methods (tuning/<env>.yaml) over `tuning` below
  - method: naive
  - logger: csv                   # TorchRL's loggers: csv, tensorboard, wandb (metrics.csv is always written)
  - launcher: joblib              # multirun (-m): joblib (local processes), basic, submitit_local, submitit_slurm

method:
  name: ${hydra:runtime.choices.method}   # a method config without its own name: the config group's choice
imports: []                       # modules imported first, e.g. one that calls torchrl_fpo.envs.register_env for your task
config_version: 6                 # the layout of this config (torchrl_fpo.runs.migrations reads older ones as this)
seed: 0
iterations: ${env.iterations}     # N, TRPO iterations
batch_size: ${env.batch_size}     # steps per TRPO batch (whole episodes)
num_envs: ${env.num_envs}         # env rows stepped together
output_dir: null                  # default: the Hydra run folder; rerunning into the same folder resumes
resume: auto                      # auto: continue from the folder's latest checkpoint; never: move it aside, start over
checkpoint_every: 10              # iterations between checkpoints (the last two kept; 0: none)
policy_every: 0                   # save the policy after every k-th update under policies/ (0: only the final one)
progress: true                    # tqdm bar
threads: null                     # torch intra-op threads (null: torch's default; 1 for parallel sweeps)
eval_every: ${oc.select:method.eval_every,${oc.select:env.eval_every,1}}  # estimate J after every k-th update (and the last); FPO's BO needs 1
tuning:                           # the methods' settings that depend on the task; tuning/<env>.yaml overrides them
  epopt_epsilon: 0.2              # EPOpt's ε: the share of the batch's episodes its update keeps
  epopt_tail: lower               # ... the lowest returns (upper: the highest)
  ucb_fit_max_points: null        # FPO-UCB's hyperparameters fit on the most recent points (null: all)
  ucb_refit_every: 1              # ... re-optimised every k-th point (1: always)
  bo_psi_search: multistart       # FPO's ψ search: multistart | grid (1-D ψ) | auto (see BOSchedule)
eval:                             # J estimation
  rollouts_per_node: null         # m; null: 5 for discrete θ, 2 for continuous
  max_nodes: 45                   # Gauss–Kronrod node budget (continuous θ)
  tol: 0.0                        # stop bisecting below this error (0: spend the budget)
final_eval:                       # the final evaluation of the trained policy
  rollouts_per_node: null         # null: 50 for discrete θ, 20 for continuous
  max_nodes: 45

hydra:
  run:                            # output_dir if given (Hydra writes nothing outside it), else a new folder
    dir: ${first_given:${output_dir},runs/${env.name}/${method.name}/seed${seed}_${now:%Y%m%d-%H%M%S}}
  sweep:                          # a multirun job's folder: runs/<method>/seed<k>/<the other overrides>, the
    dir: multirun/${now:%Y%m%d-%H%M%S}   # layout recipes/sweep.py writes (recipes/report.py reads either)
    subdir: runs/${method.name}/seed${seed}/${or_default:${hydra.job.override_dirname}}
  job:
    chdir: false
    config:
      override_dirname:             # the same folder for a rerun with other progress/threads/launcher
        exclude_keys: [method, seed, progress, threads, resume, checkpoint_every, policy_every, launcher, output_dir]
