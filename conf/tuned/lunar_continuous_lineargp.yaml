# @package _global_
# lunar_continuous, lineargp: the issue's budget (5M env frames a seed); GPRL's sizes and schedule otherwise
# (conf/algo/lineargp.yaml). Not yet tuned on held-out seeds: a first setting.
evolution:
  max_frames: 4900000    # (the generation that crosses it finishes: under the issue's 5M a seed)
