# @package _global_
# GP-DQN on LunarLander-v3 (buffer: none, the thesis' best; conf/buffer/gpdqn_lunar.yaml).
# Lunar returns are noisy (one policy spreads +-120 over fresh episodes): 20 assessment episodes
# per new individual, and every survivor gets 10 more each generation (reassess_episodes), so
# an individual that stays is measured on ever more episodes and a lucky one drops out (without
# it, the 5 seeds' best.json gave -8.7 +- 31.0: in-run fitness 72-136 re-measured at -1 to 35).
# 2 training episodes keep generations cheap. One DQN update per 2 env steps, on those 2 steps
# (train_freq 2; the hard target copied every 100 updates, 200 env steps as before): the 5 seeds
# gave 97.1 +- 65.0 in 18.2 min each, against 94.9 +- 75.8 in 24.1 min with an update every
# step, and it meets the training throughput target (scripts/bench.py gpdqn: 0.58x raw, 0.45x
# with train_freq 1). train_freq 4 gave 69.1 and 58.7 on seeds 0 and 1 (161.4, 2.0 with 1);
# train_freq 8 was behind on seed 0 (population mean return -58 against -30 at generation 100).
# mu = lambda = 40 (DESIGN default 20): a bigger population finds landers sooner per episode
# (seed 0 probe: population-mean return +35 against -29 for mu = 20 at the same 125k
# episodes). A frame budget, not a generation count, bounds the run: 25M frames take about 18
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
  dqn:
    train_freq: 2
target:
  interval: 100
