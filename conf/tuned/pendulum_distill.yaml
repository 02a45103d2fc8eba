# @package _global_
# Pendulum-v1 distilled (teacher=sac: PPO is weak here): the issue's budget (5M frames a seed,
# the teacher's included). Not yet tuned on held-out seeds: a first setting.
evolution:
  max_frames: 5000000
