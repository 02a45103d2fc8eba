# SAC teacher, Box action spaces (TorchRL: TanhNormal ProbabilisticActor, twin Q critics, SACLoss,
# SoftUpdate, Collector, replay buffer; as TorchRL's sota-implementations/sac): its settings for
# Pendulum-v1 (4 lanes x 8 steps, 8 updates each, 24k frames) are the schema's defaults
# (gp_torchrl/rl/teacher.py), which teacher=auto also gives a Box env
defaults:
  - /schema/teacher/sac@_here_
  - _self_
