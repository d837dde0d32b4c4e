# FPO-FITBO(A): ψ by BO with FITBO (moment-matched), the GP conditioned on the action fingerprint.
defaults:
  - fpo
  - override /surrogate@schedule.surrogate: fitbo
  - _self_

name: fpo_fitbo_a
schedule:
  fingerprint: action
