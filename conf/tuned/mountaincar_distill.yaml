# @package _global_
# MountainCar, distilled from a DQN teacher (run with teacher=dqn: PPO rarely finds the goal of
# this sparse task): sparse linear trees in position and velocity, each with a variable, 5
# offspring fitted per one assessed, states weighted by the teacher's Q gap (seed 0: -133.6 at
# complexity 5 without these three, -107.6 at 7 with them; docs/distill.md), every individual
# within complexity 20; the pick validated and pruned on paired episodes
evolution:
  mu: 40
  lambda_: 40
  generations: 30
  height_limit: 5
  complexity_limit: 20
algo:
  eval_episodes: 10
  reassess_episodes: 5
  init: linear
  linear_terms: [1, 2]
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
