# @package _global_
# lunar_continuous, treegp: the issue's budget (5M env frames a seed); GPRL's sizes and schedule otherwise
# (conf/algo/treegp.yaml). Not yet tuned on held-out seeds: a first setting.
evolution:
  max_frames: 4750000    # (the generation that crosses it finishes, up to ~210k: under 5M a seed)
