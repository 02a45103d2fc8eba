# @package _global_
# GP-DQN on LunarLander-v3 (buffer: none, the thesis' best; conf/buffer/lunar.yaml).
# Lunar returns are noisy: 20 assessment episodes keep lucky individuals from being selected
# (with 3, a fitness of 52.6 re-measured at -93 on 100 fresh episodes); 2 training episodes
# keep generations cheap. Exploratory, seed 0 only: fitness 69.5 at generation 150 (13 min
# with a second run on the other core), re-measured 43.1 +- 91.4 on 100 fresh episodes,
# complexity 14. No 5-seed result yet.
evolution:
  generations: 250
  height_limit: 6
algo:
  train_episodes: 2
  eval_episodes: 20
