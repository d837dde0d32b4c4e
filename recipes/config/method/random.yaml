# Random: ψ ~ Uniform(ψ domain), redrawn every iteration.
name: random
schedule:
  _target_: torchrl_fpo.schedules.RandomSchedule
  _partial_: true
  seed: ${seed}
processor: null
