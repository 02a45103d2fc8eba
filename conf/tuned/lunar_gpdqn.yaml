# @package _global_
# GP-DQN on LunarLander-v3: 5 seeds 97.1 +- 65.0 in 18.2 min each (history: docs/tuning-history.md)
evolution:
  mu: 40                 # a bigger population finds landers sooner per episode
  lambda_: 40
  generations: 300
  max_frames: 25000000   # the frame budget bounds the run (~18 min), not the generations
  height_limit: 6
algo:
  train_episodes: 2      # keeps generations cheap
  eval_episodes: 20      # Lunar returns are noisy (+-120 over fresh episodes)
  reassess_episodes: 10  # survivors measured on ever more episodes: lucky ones drop out
  dqn:
    train_freq: 2        # one update per 2 env steps: as good, faster (4 and 8 were behind)
target:
  interval: 100          # 100 updates = 200 env steps, as before train_freq 2
