# MountainCar: rl-baselines3-zoo's DQN laid out as SB3 runs it (1 env, 8 updates per 16 steps; a
# target copy every 600 env steps = 300 updates; lr 4e-3, batch 128, buffer 10k, gamma 0.98,
# epsilon to 0.07 over 24k of 120k frames): seed 0 scored -101.9 on 100 episodes (docs/distill.md)
envs: 1
steps: 16
updates: 8
buffer_size: 10000
lr: 0.004
gamma: 0.98
target_interval: 300
eps_end: 0.07
eps_frames: 24000
max_frames: 120000
eval_every: 625            # every 10k frames
eval_episodes: 10
stop_return: -100
target_return: -110
attempts: 2                # a teacher below target_return is trained again from other seeds
