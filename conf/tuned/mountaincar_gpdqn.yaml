# @package _global_
# GP-DQN on MountainCar-v0 (buffer: shared, the thesis' best; conf/buffer/gpdqn_mountaincar.yaml).
# Returns vary a lot with the start position: more assessment episodes make selection reliable.
evolution:
  generations: 30
  # NSGA-II takes copies of one (return, complexity) only after every distinct point: without it
  # copies of the trivial policies at -200 and complexity 3 filled 16 to 18 of the 20 places in
  # four of five seeds (README)
  distinct_objectives: true
algo:
  eval_episodes: 20
  # the memetic constant search (gp_torchrl/constant_search.py; not in the thesis): each
  # generation the 4 fittest greedy policies get 4 paired (1+4) steps on 50 common start states
  # (the best of 4 mutants against the parent). Half of the mutants come from the mutation; of
  # the others 30 % insert a new constant term (add(s, c) / mul(s, c)), 30 % of the rest shrink
  # (mutShrink: complexity can fall on ties), the rest are constant steps (README, MountainCar)
  constant_search:
    top: 4
    steps: 4
    episodes: 50
    mutants: 4
    mutation_rate: 0.5
    insert_rate: 0.3
    shrink_rate: 0.3
# best.json's pick pruned: nodes replaced by an argument while 50 paired episodes lose nothing
final_prune:
  episodes: 50
