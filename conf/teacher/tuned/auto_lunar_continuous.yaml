# LunarLanderContinuous: Box PPO with ppo_lunar_continuous.yaml's settings (SAC at the schema's
# Pendulum-sized defaults would train 24k frames)
defaults:
  - /teacher/ppo@_here_
  - ppo_lunar_continuous@_here_
