# The policy and critic as the paper built them (rllab's): unit initial standard deviation, raw observations,
# a critic that does not see the time left. The cliff walker's setting. Overrides of default.yaml.
defaults:
  - default
  - _self_
init_log_std: 0.0         # the policy's initial log standard deviation
obs_norm: false           # no observation normalisation (obs_norm_clip then unused)
critic_time: false        # the critic does not read the fraction of the episode left
