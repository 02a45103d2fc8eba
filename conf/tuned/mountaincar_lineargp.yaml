# @package _global_
# Linear GP on MountainCar-v0 (3 actions: argmax over 3 output registers), sized for 2 cores.
evolution:
  mu: 50
  lambda_: 50
  generations: 25
algo:
  init_min_length: 5           # Videau's 2..5 instruction programs shrink under deletion (0.6 vs
  init_max_length: 15          # insertion 0.3): seen stuck at one instruction and ~210 on CartPole
  reevaluation:
    simulation_budget: 5
    budget_schedule: [[10, 10], [25, 20], [40, 40]]
  # best.json: the highest mean return among those with >= 10 episodes (Videau's pick, the least
  # complex among the most re-assessed, chose an early x3 > x0 at 128 on CartPole seed 0)
  final_pick: best
  # the memetic constant search (gp_torchrl/constant_search.py; not in Videau's code): each
  # generation the 8 fittest get 4 paired (1+1) steps on 50 common start states, half of the
  # mutants by constant steps, half by the mutation. Without it every seed stopped at the
  # bang-bang "push with the velocity" (-117 to -136): the start direction needs a threshold on
  # the position near -0.49 that noisy selection does not climb to (README).
  # 30 % of the others insert a term r = x + c or r = x * c whose new constant c comes as 96
  # mutants at once, c evenly spaced over the constants' range 1 .. 10 (0.095 apart): the best
  # of them stands for the insertion (the threshold needs c within about 0.05 of its value,
  # README). 20 paired episodes a step (MountainCar's return hangs on the start position alone)
  # pay for the larger grid.
  constant_search:
    top: 8
    steps: 4
    episodes: 20
    mutation_rate: 0.5
    insert_rate: 0.3
    insert_grid: 96
# best.json: the pick and the 9 next fittest run 100 paired fresh episodes, the best mean is kept
final_validation:
  candidates: 10
  episodes: 100
