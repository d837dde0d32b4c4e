# @package _global_
# Local processes (hydra-joblib-launcher, installed with the package): multirun jobs n_jobs at a time,
#   python recipes/train.py -m method=naive,random 'seed=range(3)' threads=1
# (threads=1: one torch thread per job, so jobs do not fight over the cores).
defaults:
  - override /hydra/launcher: joblib

hydra:
  launcher:
    n_jobs: 2                 # jobs at a time (-1: one per CPU)
    backend: loky             # separate processes
