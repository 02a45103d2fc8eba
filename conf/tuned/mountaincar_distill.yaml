# @package _global_
# MountainCar, distilled from a DQN teacher (run with teacher=dqn: PPO rarely finds the goal of
# this sparse task): 80 + 80 for 120 generations from random trees of every primitive, term
# mutations, 5 offspring fitted per one assessed, states weighted by the teacher's Q gap, every
# individual within complexity 20; the pick the best of 20 candidates on 300 paired episodes,
# then pruned. 5 seeds: -105.3 (40 + 40 for 30 generations from linear trees, the best of 10 on
# 100: -107.1; docs/distill.md)
evolution:
  mu: 80
  lambda_: 80
  generations: 120
  height_limit: 5
  complexity_limit: 20
algo:
  eval_episodes: 10
  reassess_episodes: 5
  init: halfandhalf
  prescreen: 5
  fit:
    weight: gap
  term_mutation_rate: 0.3
final_validation:
  candidates: 20
  episodes: 300
final_prune:
  episodes: 30
  max_steps: 10
