# FPO-UCB(A): ψ by BO with UCB (κ = 2), the GP conditioned on the action fingerprint.
defaults:
  - fpo
  - _self_

name: fpo_ucb_a
schedule:
  fingerprint: action
