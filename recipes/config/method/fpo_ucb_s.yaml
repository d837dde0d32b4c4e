# FPO-UCB(S): ψ by BO with UCB (κ = 2), the GP conditioned on the state fingerprint.
defaults:
  - fpo
  - _self_

name: fpo_ucb_s
schedule:
  fingerprint: state
