# @package _global_
# GP-DQN (Algorithm 3 of the thesis): Q-trees trained by DQN, selected by NSGA-II. Every key's
# default and doc: the schema (gp_torchrl/algorithms/gpdqn.py, dqn_training.py; the table in
# docs/configuration.md); the thesis' values are the defaults, so nothing here differs.
defaults:
  - /schema/algo/gpdqn@algo
  - _self_
