# LunarLander: rl-baselines3-zoo's PPO (the schema's defaults: 16 lanes x 1024 steps, minibatches
# of 64 for 4 epochs, gamma 0.999, gae 0.98, entropy 0.01), which learns more per frame than a
# wide layout (docs/distill.md; seed 5: 266.97 +- 22.71 on 100 episodes at 1.5M frames, 11.7 min
# on a loaded machine), so that the students keep 3M of a seed's 5M frames
max_frames: 1500000
eval_every: 4       # a greedy measure every 65k frames (20 episodes)
stop_return: 270
target_return: 200
