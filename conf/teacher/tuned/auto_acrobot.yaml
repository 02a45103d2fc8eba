# Acrobot: DQN at rl-baselines3-zoo's Acrobot settings (dqn.yaml)
defaults:
  - /teacher/dqn@_here_
