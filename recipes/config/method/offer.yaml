# OFFER (Ciosek & Whiteson 2017): θ ~ q_ψ with importance weights p/q_ψ on the policy step; ψ moved after
# every batch by a projected step that reduces the weighted gradient estimate's second moment (docs/algorithm.md).
name: offer
schedule:                      # the schedule is also the batch processor
  _target_: torchrl_fpo.baselines.OFFER
  _partial_: true
  beta: 0.05                   # step on log(second moment), in ψ units
  margin: 0.01                 # ψ kept this fraction of its range inside its bounds
processor: null
