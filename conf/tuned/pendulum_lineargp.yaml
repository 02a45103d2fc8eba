# @package _global_
# pendulum, lineargp: the issue's budget (5M env frames a seed); GPRL's sizes and schedule otherwise
# (conf/algo/lineargp.yaml). Not yet tuned on held-out seeds: a first setting.
evolution:
  max_frames: 5000000
