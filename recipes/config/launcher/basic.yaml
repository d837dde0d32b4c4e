# @package _global_
# Hydra's basic launcher: multirun jobs one after another in this process.
defaults:
  - override /hydra/launcher: basic
