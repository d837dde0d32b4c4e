# FPO-FITBO(A) with a broad prior on the noise variance of the standardised J:
# log σ_n² ~ N(log 0.1, 1.5) instead of the FITBO reference's N(log 1e-3, 0.1), which suits nearly
# noiseless objectives. J of the next policy is noisy as a function of the GP's inputs (a stochastic
# TRPO step), and under the tight prior the samples explain that noise with very short lengthscales.
defaults:
  - fpo_fitbo_a
  - _self_

name: fpo_fitbo_a_broad
schedule:
  surrogate:
    noise_prior_median: 0.1
    noise_prior_log_var: 1.5
