# @package _global_
# Policy-gradient GP: GP-DQN's (mu + lambda) loop where each new individual's constants are
# trained by REINFORCE with a value baseline or PPO's clipped objective (algo.pg.loss) instead
# of Q-updates; fitness stays the greedy return (gp_torchrl/algorithms/pg.py; every key's
# default and doc: docs/configuration.md).
defaults:
  - /schema/algo/pg@algo
  - _self_
