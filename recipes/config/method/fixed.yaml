# Fixed(x): ψ = x every iteration. Give x: method.schedule.psi=[0.5,0.5] (cliff) or [0.3] (Ant).
name: fixed
schedule:
  _target_: torchrl_fpo.schedules.FixedSchedule
  _partial_: true
  psi: ???
processor: null
