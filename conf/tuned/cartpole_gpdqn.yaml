# @package _global_
# GP-DQN on CartPole-v1 (buffer: none, the thesis' best; conf/buffer/cartpole.yaml)
evolution:
  generations: 40
