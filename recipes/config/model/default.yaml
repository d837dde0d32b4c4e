# How the policy and the critic are built (their layers: the task's env.policy / env.critic), the MuJoCo
# tasks' setting, chosen by the same ablation as optimizer=trpo.
init_log_std: -1.0        # the policy's initial log standard deviation (std 0.37: at std 1, Ant's control cost
                          # exceeds its healthy reward, and the policy learns to fall; the ablation)
obs_norm: true            # running observation normalisation (policy and critic), updated once per batch
obs_norm_clip: 10.0
critic_time: true         # the critic reads the fraction of the episode left, (H - t) / H
