# ALOQ (Paul et al. 2018): Bayesian optimisation of the policy's parameters with Bayesian quadrature over θ, in
# its own loop: one rollout per iteration (`iterations` counts rollouts), J of the incumbent every 10th.
name: aloq
loop: aloq
eval_every: 10
aloq:
  bound: 2.0                 # each policy parameter searched in [-2, 2]
  init_points: 20            # Sobol design before the GP
  quadrature_nodes: 10       # Gauss–Legendre nodes for the θ-marginal (continuous θ)
  theta_grid: 101            # θ candidates for the variance-reduction step
  num_restarts: 5            # the EI optimiser (botorch.optim.optimize_acqf)
  raw_samples: 256
