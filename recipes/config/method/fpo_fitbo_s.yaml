# FPO-FITBO(S): ψ by BO with FITBO (moment-matched), the GP conditioned on the state fingerprint.
defaults:
  - fpo
  - override /surrogate@schedule.surrogate: fitbo
  - _self_

name: fpo_fitbo_s
schedule:
  fingerprint: state
