# FPO-FITBO's surrogate: joint posterior samples of the hyperparameters, the noise and η; the
# moment-matched FITBO acquisition.
_target_: torchrl_fpo.bo.surrogates.FITBOSurrogate
num_samples: 20             # M joint posterior samples
burn_in: 300                # first chain burn-in (the reference's)
warm_burn_in: 10            # later calls continue the chains
max_points: 100             # hyperparameters sampled on the most recent points (bounded cost)
reference_variance: false
likelihood: warped          # the positive-g model normalised by the orthant probability; 'linearised': FITBO's linearised likelihood
per_dimension: false
noise_prior_median: 1.0e-3    # log σ_n² ~ N(log median, log_var) on standardised J: the FITBO reference's prior
noise_prior_log_var: 0.1
seed: ${seed}
