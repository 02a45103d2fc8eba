# @package _global_
# pendulum, treegp: the issue's budget (5M env frames a seed); GPRL's sizes and schedule otherwise
# (conf/algo/treegp.yaml). Not yet tuned on held-out seeds: a first setting.
evolution:
  max_frames: 4900000    # (the generation that crosses it finishes: under the issue's 5M a seed)
