# Best GP-DQN settings for MountainCar-v0 (values only; the buffer choice lives in env/).
algo:
  train_episodes: 10
