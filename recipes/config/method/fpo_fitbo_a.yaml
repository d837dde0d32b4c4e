# FPO-FITBO(A): ψ by BO with FITBO (moment-matched), the GP conditioned on the action fingerprint; FITBO's
# hyperparameters sampled under its default, the warped likelihood (the positive-g model normalised by the
# orthant probability). fpo_fitbo_a_linearised: the linearised likelihood instead.
defaults:
  - fpo
  - override /surrogate@schedule.surrogate: fitbo
  - _self_

name: fpo_fitbo_a
schedule:
  fingerprint: action
