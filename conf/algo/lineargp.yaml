# @package _global_
# Linear GP (Videau et al. 2022, Brameier & Banzhaf register machines): mutation only, one
# episode per new program plus re-evaluation rounds, tournament survivors
# (gp_torchrl/algorithms/lineargp.py; every key's default and doc: docs/configuration.md).
defaults:
  - /schema/algo/lineargp@algo
  - _self_

algo:
  reevaluation:
    budget_schedule: [[50, 10], [100, 20], [190, 50]]  # GPRL's CartPole schedule: g -> budget v
evolution:
  mu: 100                      # GPRL's sizes (mu = lambda = 100, 200 generations)
  lambda_: 100
  generations: 200
  cxpb: 0.0                    # mutation only
  mutpb: 1.0
