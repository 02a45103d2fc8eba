# @package _global_
# GP-DQN on MountainCar-v0 (buffer: shared, the thesis' best; conf/buffer/mountaincar.yaml).
# Returns vary a lot with the start position: more assessment episodes make selection reliable.
evolution:
  generations: 30
algo:
  eval_episodes: 20
