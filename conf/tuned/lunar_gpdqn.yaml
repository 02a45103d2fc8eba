# @package _global_
# GP-DQN on LunarLander-v3 (buffer: none, the thesis' best; conf/buffer/lunar.yaml).
# Lunar returns are noisy: 20 assessment episodes keep lucky individuals from being selected
# (with 3, a fitness of 52.6 re-measured at -93 on 100 fresh episodes); 2 training episodes
# keep generations cheap. 5 seeds (results/lunar_gpdqn): best.json -8.7 +- 31.0 on 100 fresh
# episodes (best seed 34.7), about 14 min per seed with two seeds side by side.
evolution:
  generations: 250
  height_limit: 6
algo:
  train_episodes: 2
  eval_episodes: 20
