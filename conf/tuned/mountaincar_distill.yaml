# @package _global_
# MountainCar, distilled from a DQN teacher (run with teacher=dqn: PPO rarely finds the goal of
# this sparse task): 80 + 80 for 240 generations from random trees of every primitive, term
# mutations, 5 offspring fitted per one assessed, states weighted by the teacher's Q gap, every
# individual within complexity 20; then the final search (the 5 fittest of the 20 candidates,
# 30 paired (1+8) return steps each), the pick the best of the 20 on 300 paired episodes, then
# pruned. 5 seeds: -104.8 (120 generations: -105.06, without the final search -105.3; 40 + 40
# for 30 generations from linear trees, the best of 10 on 100: -107.1; docs/distill.md)
evolution:
  mu: 80
  lambda_: 80
  generations: 240
  height_limit: 5
  complexity_limit: 20
algo:
  prescreen: 5
  fit:
    weight: gap
  term_mutation_rate: 0.3
final_validation:
  candidates: 20
  episodes: 300
final_search:
  top: 5
  steps: 30
  mutants: 8
  mutation_rate: 0.3
  insert_rate: 0.1
  shrink_rate: 0.1
  max_complexity: 20
final_prune:
  episodes: 30
  max_steps: 10
