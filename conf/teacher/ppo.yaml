# PPO teacher (TorchRL: ProbabilisticActor, categorical head, ClipPPOLoss, GAE, Collector);
# rl-baselines3-zoo's LunarLander settings are the schema's defaults (gp_torchrl/rl/teacher.py)
defaults:
  - /schema/teacher/ppo@_here_
  - _self_
