# TorchRL's WandbLogger (the loggers extra); one wandb run per run folder, named <env>-<method>-seed<k>, with the run's config; offline by default: `wandb sync` uploads later
backend: wandb
wandb_kwargs:
  project: torchrl-fpo
  mode: offline
