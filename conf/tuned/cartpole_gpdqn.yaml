# @package _global_
# GP-DQN on CartPole-v1 (buffer: none, the thesis' best; conf/buffer/cartpole.yaml).
# 10 assessment episodes: with 5, a policy that fails now and then can score 500 by luck and be
# recommended (seen: fitness 500, re-measured 280.7 on 100 fresh episodes). train_freq 8: one
# update per 8 env steps on the 8 steps just collected (seed 0: 500.0, complexity 4, against
# 500.0, complexity 6 with an update every step; about 2x the frames/s).
evolution:
  generations: 40
algo:
  eval_episodes: 10
  dqn:
    train_freq: 8
