# The policy and critic as the paper built them (rllab's): unit initial standard deviation, raw observations,
# a critic that does not see the time left. The cliff walker's setting.
init_log_std: 0.0         # the policy's initial log standard deviation
obs_norm: false           # running observation normalisation (policy and critic)
obs_norm_clip: 10.0
critic_time: false        # the critic reads the fraction of the episode left
