# FPO-UCB(A) with the GP on a robust monotone warp of J (median / MAD, then bilog) instead of J itself.
defaults:
  - fpo_ucb_a
  - _self_

name: fpo_ucb_a_bilog
schedule:
  surrogate:
    output_warp: bilog
