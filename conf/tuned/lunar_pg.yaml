# @package _global_
# Policy-gradient GP on LunarLander-v3: GP-DQN's LunarLander settings (its tuned file) with pg's
# defaults (REINFORCE with a value baseline); probed on seeds 5 and 6 only (0-4 are scored)
evolution:
  mu: 40
  lambda_: 40
  generations: 300
  max_frames: 25000000   # the frame budget bounds the run, as GP-DQN's
  height_limit: 6
algo:
  train_episodes: 2
  eval_episodes: 20
  reassess_episodes: 10
