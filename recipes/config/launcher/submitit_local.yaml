# @package _global_
# submitit on the local machine (the `launchers` extra): each multirun job a local submitit job, with
# submitit's preemption/timeout handling (a requeued job resumes from its checkpoint).
defaults:
  - override /hydra/launcher: submitit_local

hydra:
  launcher:
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
    timeout_min: 240
    cpus_per_task: 1
    nodes: 1
    tasks_per_node: 1
    mem_gb: 4
