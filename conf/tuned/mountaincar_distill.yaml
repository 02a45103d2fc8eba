# @package _global_
# MountainCar, distilled from a DQN teacher (run with teacher=dqn: PPO rarely finds the goal of
# this sparse task): 80 + 80 for 60 generations from random trees of every primitive, term
# mutations, 5 offspring fitted per one assessed, states weighted by the teacher's Q gap, every
# individual within complexity 20; the pick validated and pruned on paired episodes. (40 + 40 for
# 30 generations from linear trees: -107.1 over 5 seeds; 80 + 80 for 60: -105.75; docs/distill.md)
evolution:
  mu: 80
  lambda_: 80
  generations: 60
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
  candidates: 10
  episodes: 100
final_prune:
  episodes: 30
  max_steps: 10
