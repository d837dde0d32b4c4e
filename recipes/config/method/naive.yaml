# Naive: θ ~ p(θ) every iteration.
name: naive
schedule:
  _target_: torchrl_fpo.schedules.NaiveSchedule
  _partial_: true
processor: null
