# TorchRL's WandbLogger (needs `pip install wandb`); offline by default: `wandb sync` uploads later
backend: wandb
wandb_kwargs:
  project: torchrl-fpo
  mode: offline
