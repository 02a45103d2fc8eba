# MountainCar: rl-baselines3-zoo's DQN (lr 4e-3, batch 128, buffer 10k, gamma 0.98, 8 updates per
# 16 frames, target every 600 updates, epsilon to 0.07 over 20 % of 120k frames): about -101
envs: 16
steps: 1
updates: 8
batch_size: 128
buffer_size: 10000
learning_starts: 1000
lr: 0.004
gamma: 0.98
target_interval: 600
eps_end: 0.07
eps_frames: 24000
max_frames: 150000
eval_every: 625            # every 10k frames
eval_episodes: 10
stop_return: -100
target_return: -110
