# FPO-UCB's surrogate: the GP's hyperparameters by maximum marginal likelihood, acquisition μ + κσ.
_target_: torchrl_fpo.bo.surrogates.UCBSurrogate
kappa: 2.0
per_dimension: false
refit_every: ${tuning.ucb_refit_every}  # hyperparameters re-optimised every k-th point (the task's; 1: always)
fit_max_points: ${tuning.ucb_fit_max_points}  # hyperparameters fit on the most recent points (the task's; null: all)
output_warp: none          # what the GP models: J (none) or a robust monotone warp of J (bilog: median / MAD, then
                           # sign(z)·log(1 + |z|)), so one catastrophic J does not dominate the fit
