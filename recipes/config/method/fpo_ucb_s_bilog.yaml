# FPO-UCB(S) with the GP on a robust monotone warp of J (median / MAD, then bilog) instead of J itself.
defaults:
  - fpo_ucb_s
  - _self_

name: fpo_ucb_s_bilog
schedule:
  surrogate:
    output_warp: bilog
