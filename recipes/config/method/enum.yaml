# Enum (discrete θ only): the batch split evenly over the support, each episode's steps weighted by p(θ_l)·M/M_l (M episodes, M_l with θ_l).
name: enum
schedule:                      # ψ is unused (θ is pinned per row); logged as the true ψ
  _target_: torchrl_fpo.schedules.NaiveSchedule
  _partial_: true
processor:
  _target_: torchrl_fpo.baselines.Enum
