# FPO-FITBO(S) with the warped likelihood: FITBO's hyperparameters sampled under the positive-g model
# normalised by the orthant probability, instead of the linearised likelihood.
defaults:
  - fpo_fitbo_s
  - _self_

name: fpo_fitbo_s_warped
schedule:
  surrogate:
    likelihood: warped
