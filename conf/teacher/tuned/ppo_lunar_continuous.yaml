# LunarLanderContinuous: rl-baselines3-zoo's PPO (the schema's defaults: 16 lanes x 1024 steps,
# minibatches of 64 for 4 epochs, gamma 0.999, gae 0.98, entropy 0.01) with the Box head of
# TorchRL's ppo_mujoco (a tanh-squashed Normal, a state-independent scale). Per frame it learns
# faster than ppo_lunar.yaml's wide layout (seed 6 at 1.2M frames: 245.8 against 156.3), and
# the frames are what a seed's 5M budget counts (docs/continuous.md): 1M, then the students
max_frames: 1000000
eval_every: 4       # a greedy measure every 65k frames (20 episodes)
stop_return: 260
target_return: 150  # the students can beat their teacher (seed 5: 229 from a 206 teacher)
