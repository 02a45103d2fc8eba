# SAC teacher, Box action spaces (TorchRL: TanhNormal ProbabilisticActor, twin Q critics, SACLoss,
# SoftUpdate, Collector, replay buffer; as TorchRL's sota-implementations/sac)
defaults:
  - /schema/teacher/sac@_here_
  - _self_
activation: relu
envs: 4                   # collector lanes
steps: 8                  # steps per lane per collector batch
updates: 8                # gradient updates per collector batch
lr: 0.001                 # Adam
gamma: 0.99
grad_clip: 10.0
max_frames: 24000
eval_every: 100           # collector batches between greedy measures (best weights kept)
eval_episodes: 10
