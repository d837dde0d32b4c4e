# @package _global_
# SLURM through submitit (the `launchers` extra): one array job, each multirun job a task. Preempted or
# timed-out tasks are requeued (up to max_num_timeout times) and resume from their latest checkpoint.
#   python recipes/train.py -m launcher=submitit_slurm hydra.launcher.partition=cpu \
#       env=half_cheetah_sre method=fpo_ucb_s,naive,random,enum 'seed=range(10)' threads=1
defaults:
  - override /hydra/launcher: submitit_slurm

hydra:
  launcher:
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
    partition: null           # your cluster's partition
    timeout_min: 240          # per task; a task that runs out is requeued and resumes
    cpus_per_task: 1
    mem_gb: 4
    nodes: 1
    tasks_per_node: 1
    max_num_timeout: 5        # requeues after a timeout or preemption
    array_parallelism: 256    # tasks running at a time
    signal_delay_s: 120       # SIGUSR2 this long before the time limit: submitit requeues the task
