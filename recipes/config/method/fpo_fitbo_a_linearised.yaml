# FPO-FITBO(A) with FITBO's linearised likelihood (the FITBO reference's approximation) instead of the
# warped one: about half the proposal time, and behind the warped likelihood on the cliff walker.
defaults:
  - fpo_fitbo_a
  - _self_

name: fpo_fitbo_a_linearised
schedule:
  surrogate:
    likelihood: linearised
