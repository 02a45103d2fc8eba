# @package _global_
# CartPole distilled from a PPO teacher: small trees (height 4), 5 episodes per new individual,
# the pick validated and pruned on paired episodes (a 2-tree argmax needs about 6 nodes)
evolution:
  mu: 40
  lambda_: 40
  generations: 20
  height_limit: 4
  init_max_depth: 2
algo:
  eval_episodes: 5
  reassess_episodes: 3
final_validation:
  candidates: 10
  episodes: 50
final_prune:
  episodes: 20
