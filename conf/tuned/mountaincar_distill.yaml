# @package _global_
# MountainCar, distilled from a DQN teacher (run with teacher=dqn: PPO rarely finds the goal of
# this sparse task); 3 trees of height 5 at most, the pick validated and pruned on paired episodes
evolution:
  mu: 40
  lambda_: 40
  generations: 30
  height_limit: 5
algo:
  eval_episodes: 10
  reassess_episodes: 5
final_validation:
  candidates: 10
  episodes: 100
final_prune:
  episodes: 30
  max_steps: 10
