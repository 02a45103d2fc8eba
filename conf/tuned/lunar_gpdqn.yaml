# @package _global_
# GP-DQN on LunarLander-v3 (buffer: none, the thesis' best; conf/buffer/lunar.yaml).
# Lunar returns are noisy (one policy spreads +-120 over fresh episodes): 20 assessment episodes
# per new individual, and every survivor gets 10 more each generation (reassess_episodes), so
# an individual that stays is measured on ever more episodes and a lucky one drops out (without
# it, the 5 seeds' best.json gave -8.7 +- 31.0: in-run fitness 72-136 re-measured at -1 to 35).
# 2 training episodes keep generations cheap, with an update every env step (train_freq 8,
# 8x fewer updates, was behind on seed 0: mean return of the population -58 against -30 at
# generation 100).
evolution:
  generations: 250
  height_limit: 6
algo:
  train_episodes: 2
  eval_episodes: 20
  reassess_episodes: 10
