# @package _global_
# GP-DQN on CartPole-v1 (buffer: none, the thesis' best; conf/buffer/cartpole.yaml).
# 10 assessment episodes: with 5, a policy that fails now and then can score 500 by luck and be
# recommended (seen: fitness 500, re-measured 280.7 on 100 fresh episodes).
evolution:
  generations: 40
algo:
  eval_episodes: 10
