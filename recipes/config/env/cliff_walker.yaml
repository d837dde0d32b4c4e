# Cliff walker: θ ~ Beta(2, 1), cliff at 1 + θ, fall reward -5000.
defaults:
  - override /optimizer@_global_.optimizer: trpo_rllab   # the paper's TRPO settings (recipes/config/optimizer/)
  - override /model@_global_.model: rllab                # ... and its policy and critic (recipes/config/model/)
name: cliff_walker
horizon: 500
iterations: 500
batch_size: 10000
num_envs: 20
options:                  # passed to torchrl_fpo.envs.make_env
  fall_reward: -5000.0
  horizon: ${env.horizon}
  prior_concentration: [2.0, 1.0]
  psi_low: 0.1
  psi_high: 5.0
policy:
  hidden: [5, 5]          # 47 parameters, as in the paper
  activation: tanh
critic:
  hidden: [64, 64]
  activation: tanh
  in_keys: [observation, theta]
