# LunarLander: PPO with ppo_lunar.yaml's settings
defaults:
  - /teacher/ppo@_here_
  - ppo_lunar@_here_
