# algo=distill's default: the env's own teacher (conf/teacher/tuned/auto_<env>.yaml: the kind and
# settings that reach the env's target), else SAC for Box actions and PPO for discrete ones, at
# the schema's defaults (gp_torchrl/rl/teacher.py, concrete_teacher)
defaults:
  - /schema/teacher/auto@_here_
  - _self_
