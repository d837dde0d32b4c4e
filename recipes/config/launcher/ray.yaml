# @package _global_
# Ray tasks (the ray extra; a launcher of this package on Ray directly): each multirun job a Ray task with
# num_cpus CPUs, on a Ray instance of this host or the cluster at hydra.launcher.address ("auto": the one
# `ray start` joined), e.g.  RAY_ADDRESS=auto python recipes/train.py -m launcher=ray method=naive,random
defaults:
  - override /hydra/launcher: torchrl_fpo_ray

hydra:
  launcher:
    address: ${oc.env:RAY_ADDRESS,null}
    num_cpus: 1
