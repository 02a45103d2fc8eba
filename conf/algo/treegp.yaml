# @package _global_
# Tree GP (Videau et al. 2022): policies as typed trees, NSGA-II on (mean return, complexity),
# re-evaluation of the fittest on a growing simulation budget (gp_torchrl/algorithms/treegp.py;
# every key's default and doc: docs/configuration.md). Here: GPRL's own sizes and schedule.
defaults:
  - /schema/algo/treegp@algo
  - _self_

algo:
  reevaluation:
    budget_schedule: [[50, 10], [100, 20], [190, 50]]  # GPRL's CartPole schedule: g -> budget v
evolution:
  mu: 100                      # GPRL's sizes (mu = lambda = 100, 200 generations)
  lambda_: 100
  generations: 200
  cxpb: 0.1                    # GPRL's varOr rates
  mutpb: 0.9
  height_limit: 17             # GPRL's static height limit
  init_max_depth: 4            # genHalfAndHalf(1, 4), as GPRL
