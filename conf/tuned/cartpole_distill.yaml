# @package _global_
# CartPole distilled from a PPO teacher: small trees (height 4), 5 episodes per new individual,
# and the pick pruned on paired episodes (a 2-tree argmax needs about 6 nodes: 3 x2 + x3 > 0)
evolution:
  mu: 20
  lambda_: 20
  generations: 15
  height_limit: 4
  init_max_depth: 2
algo:
  eval_episodes: 5
  reassess_episodes: 3
final_prune:
  episodes: 20
