# DQN teacher (TorchRL: QValueActor MLP, EGreedyModule, Collector, replay buffer, DQNLoss,
# HardUpdate); rl-baselines3-zoo's settings: where they differ from the schema's (PPO's) values
defaults:
  - /schema/teacher/dqn@_here_
  - _self_
hidden: [256, 256]
activation: relu
envs: 4                   # collector lanes
steps: 1                  # steps per lane per collector batch
lr: 0.00063
gamma: 0.99
grad_clip: 10.0
max_frames: 200000
eval_every: 2500          # collector batches between greedy measures (best weights kept)
