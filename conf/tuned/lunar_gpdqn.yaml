# @package _global_
# GP-DQN on LunarLander-v3 (buffer: none, the thesis' best; conf/buffer/lunar.yaml).
# Lunar returns are noisy (one policy spreads +-120 over fresh episodes): 20 assessment episodes
# per new individual, and every survivor gets 10 more each generation (reassess_episodes), so
# an individual that stays is measured on ever more episodes and a lucky one drops out (without
# it, the 5 seeds' best.json gave -8.7 +- 31.0: in-run fitness 72-136 re-measured at -1 to 35).
# 2 training episodes keep generations cheap, with an update every env step (train_freq 8,
# 8x fewer updates, was behind on seed 0: mean return of the population -58 against -30 at
# generation 100).
# mu = lambda = 40 (DESIGN default 20): a bigger population finds landers sooner per episode
# (seed 0 probe: population-mean return +35 against -29 for mu = 20 at the same 125k
# episodes). A frame budget, not a generation count, bounds the run: 25M frames take about 26
# min with two runs side by side (a population of good landers makes long episodes), and a
# seed whose landers crash early gets more generations for the same time.
evolution:
  mu: 40
  lambda_: 40
  generations: 300
  max_frames: 25000000
  height_limit: 6
algo:
  train_episodes: 2
  eval_episodes: 20
  reassess_episodes: 10
