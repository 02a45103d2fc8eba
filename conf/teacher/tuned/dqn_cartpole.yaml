# CartPole: rl-baselines3-zoo's DQN (lr 2.3e-3, batch 64, buffer 100k, gamma 0.99, 128 updates per
# 256 frames, target every 10 updates, epsilon to 0.04 over 16 % of 50k frames)
steps: 64
updates: 128
batch_size: 64
buffer_size: 100000
lr: 0.0023
target_interval: 10
eps_end: 0.04
eps_frames: 8000
max_frames: 100000
eval_every: 8
eval_episodes: 10
stop_return: 500
target_return: 475
