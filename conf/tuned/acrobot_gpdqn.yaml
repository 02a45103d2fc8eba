# @package _global_
# Acrobot-v1, GP-DQN: the issue's budget (5M env frames a seed), more generations to spend it.
# Not yet tuned on held-out seeds: a first setting.
evolution:
  generations: 200
  max_frames: 4800000    # (the generation that crosses it finishes, up to ~150k: under 5M a seed)
