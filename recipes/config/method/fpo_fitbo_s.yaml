# FPO-FITBO(S): ψ by BO with FITBO (moment-matched), the GP conditioned on the state fingerprint; FITBO's
# hyperparameters sampled under its default, the warped likelihood (the positive-g model normalised by the
# orthant probability). fpo_fitbo_s_linearised: the linearised likelihood instead.
defaults:
  - fpo
  - override /surrogate@schedule.surrogate: fitbo
  - _self_

name: fpo_fitbo_s
schedule:
  fingerprint: state
