# LunarLander: rl-baselines3-zoo's PPO (gamma 0.999, gae 0.98, entropy 0.01) on 64 lanes x 256
# steps (the same 16k frames per rollout; wider steps amortise the collector's per-step cost)
# with minibatches of 1024 (8 epochs): 128 updates per rollout instead of 1024
envs: 64
steps: 256
minibatch: 1024
epochs: 8
lr: 0.0005
eval_every: 4
stop_return: 250
target_return: 200
