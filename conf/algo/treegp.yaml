# @package _global_
# Tree GP (Videau et al. 2022): policies as typed trees, NSGA-II on (mean return, complexity),
# re-evaluation of the fittest on a growing simulation budget (gp_torchrl/treegp.py).
algo:
  name: treegp
  primitives: small            # add sub mul div if_then_else gt and_ or_ (or: extended, a list)
  constant_range: [-20.0, 20.0]
  constant_mutation_rate: 0.2  # share of mutations that perturb every constant ...
  constant_sigma: 0.1          # ... by N(0, sigma * |c|); else one tree gets:
  node_replacement_rate: 0.4   # node replacement, or else subtree mutation genFull(0, 2)
  constant_search:              # memetic, off by default (not in Videau's code): each generation
    top: 0                     #   the `top` fittest with constants get `steps` paired (1+1) steps:
    steps: 1                   #   a mutant of the constants and its parent on `episodes` common
    episodes: 50               #   start states each; the mutant replaces the parent if at least
    mutants: 1                 #   as good (mutants > 1: the best of that many, (1+lambda) steps).
    rate: 0.7                  #   Each constant changes with probability `rate` (one at
    log_sigma: 0.5             #   least), by c * exp(N(0, log_sigma)) or c + N(0, sigma (|c| + 0.1))
    sigma: 0.1
    mutation_rate: 0.0         #   or, this share of the mutants, by the algorithm's mutation
    insert_rate: 0.0           #   or, this share of the others, by add(s, c) / mul(s, c) in
                               #   place of a random subtree s (c a new constant)
    shrink_rate: 0.0           #   or, this share of the others, by DEAP's mutShrink
    ties: accept               #   accept a tie, or (simpler) only from a mutant not more complex
    max_complexity: null       #   else: no mutant grows past this complexity (or its parent's)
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
