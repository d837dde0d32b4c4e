# HalfCheetah SRE's settings of the methods (over train.yaml's `tuning`; the env config holds the task only).
epopt_epsilon: 0.8          # EPOpt keeps the top 20 % (the rare event is a bonus), as the paper did
epopt_tail: upper
ucb_fit_max_points: 200     # FPO-UCB fits its GP hyperparameters on the most recent 200 points: at 1000
                            # iterations the full fit grew to seconds per iteration (benchmarks/bo_scaling.py)
ucb_refit_every: 4          # ... and re-optimises them every 4th point (the GP conditions on every point): the
                            # same ψ as a refit every iteration in 25-40 of 40 iterations (benchmarks/bo_refit.py)
bo_psi_search: grid         # ψ is one-dimensional: a 256-point grid refined by L-BFGS-B from its best point
                            # (the multi-start search's ψ at a third of its cost, benchmarks/bo_share.py)
