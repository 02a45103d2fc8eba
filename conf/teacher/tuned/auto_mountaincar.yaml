# MountainCar: DQN (PPO rarely finds the goal of this sparse task), dqn_mountaincar.yaml's settings
defaults:
  - /teacher/dqn@_here_
  - dqn_mountaincar@_here_
