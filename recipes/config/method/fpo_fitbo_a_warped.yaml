# FPO-FITBO(A) with the warped likelihood: FITBO's hyperparameters sampled under the positive-g model
# normalised by the orthant probability, instead of the linearised likelihood.
defaults:
  - fpo_fitbo_a
  - _self_

name: fpo_fitbo_a_warped
schedule:
  surrogate:
    likelihood: warped
