# CartPole-v1: GP-DQN is best without a buffer (thesis, section 5.3)
defaults:
  - none
