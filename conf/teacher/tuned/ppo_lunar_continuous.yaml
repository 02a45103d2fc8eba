# LunarLanderContinuous: ppo_lunar.yaml's layout (rl-baselines3-zoo's LunarLander PPO, the
# schema's defaults, on 64 lanes x 256 steps with minibatches of 1024 for 8 epochs), the Box
# head of TorchRL's ppo_mujoco (a tanh-squashed Normal with a state-independent scale)
envs: 64
steps: 256
minibatch: 1024
epochs: 8
lr: 0.0005
eval_every: 4
stop_return: 260
target_return: 200
