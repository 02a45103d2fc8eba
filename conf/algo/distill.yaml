# @package _global_
# Distillation: GP-DQN's (mu + lambda) loop where each new individual's constants are fitted to
# a neural teacher's outputs on a DAgger dataset instead of DQN episodes; fitness stays the real
# return on real episodes (gp_torchrl/algorithms/distill.py; every key: docs/configuration.md).
defaults:
  - /schema/algo/distill@algo
  - _self_
  - override /teacher: auto  # conf/teacher: auto (the env's own), ppo, dqn, sac, file (teacher.path=...)
