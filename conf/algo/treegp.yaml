# @package _global_
# Tree GP (Videau et al. 2022): policies as typed trees, NSGA-II on (mean return, complexity),
# re-evaluation of the fittest on a growing simulation budget (gp_torchrl/algorithms/treegp.py).
defaults:
  - /constant_search@algo.constant_search: default  # the one block (conf/constant_search/default.yaml)
  - _self_

algo:
  name: treegp
  primitives: small            # add sub mul div if_then_else gt and_ or_ (or: extended, a list)
  constant_range: [-20.0, 20.0]
  constant_mutation_rate: 0.2  # share of mutations that perturb every constant ...
  constant_sigma: 0.1          # ... by N(0, sigma * |c|); else one tree gets:
  node_replacement_rate: 0.4   # node replacement, or else subtree mutation genFull(0, 2)
  final_pick: videau           # best.json: videau = the least complex among those with at least
  final_pick_share: 0.8        #   this share of the most episodes; best = the highest mean return
  final_pick_min_episodes: 10  #   among those with at least this many episodes
  reevaluation:
    simulation_budget: 5       # rounds per generation (one more episode for parallel_update each)
    parallel_update: 16        # the fittest of population + offspring re-assessed per round
    exploration_c: 0.0         # UCB bonus c * sqrt(log(budget + offset + 1) / n); 0 in Videau's configs
    budget_schedule: [[50, 10], [100, 20], [190, 50]]  # generation > g -> budget v
evolution:
  mu: 100
  lambda_: 100
  generations: 200
  cxpb: 0.1
  mutpb: 0.9
  height_limit: 17
  init_min_depth: 1
  init_max_depth: 4
