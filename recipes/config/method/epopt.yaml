# EPOpt(ε) (Rajeswaran et al. 2017): θ ~ p(θ); after a 50-iteration warm-up the TRPO step sees only the
# episodes in the ε tail of the batch's returns (advantages on the whole batch, the critic fitted on all).
# Per-env defaults: ε = 0.2, lower tail (the cliff walker, Ant SRE); an env config may set
# `epopt: {epsilon: ..., tail: ...}` (HalfCheetah SRE: 0.8, upper, as the paper ran it).
name: epopt
epsilon: ${oc.select:env.epopt.epsilon,0.2}
tail: ${oc.select:env.epopt.tail,lower}
schedule:
  _target_: torchrl_fpo.schedules.NaiveSchedule
  _partial_: true
processor:
  _target_: torchrl_fpo.baselines.EPOpt
  epsilon: ${method.epsilon}
  tail: ${method.tail}
  warmup: 50
