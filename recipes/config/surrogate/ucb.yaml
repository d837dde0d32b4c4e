# FPO-UCB's surrogate: the GP's hyperparameters by maximum marginal likelihood, acquisition μ + κσ.
_target_: torchrl_fpo.bo.surrogates.UCBSurrogate
kappa: 2.0
per_dimension: false
refit_every: ${oc.select:env.ucb_refit_every,1}  # hyperparameters re-optimised every k-th point (1: always)
fit_max_points: ${oc.select:env.ucb_fit_max_points,null}  # hyperparameters fit on the most recent points (null: all)
output_warp: none          # what the GP models: J (none) or a robust monotone warp of J (bilog: median / MAD, then
                           # sign(z)·log(1 + |z|)), so one catastrophic J does not dominate the fit
