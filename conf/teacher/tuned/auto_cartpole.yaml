# CartPole: PPO with ppo_cartpole.yaml's settings
defaults:
  - /teacher/ppo@_here_
  - ppo_cartpole@_here_
