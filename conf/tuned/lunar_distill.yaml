# @package _global_
# LunarLander distilled from a PPO teacher: a frame budget that the teacher's frames count
# against (4.6M, so the last generation ends under 5M), trees of height 5 at most
evolution:
  mu: 40
  lambda_: 40
  generations: 300
  max_frames: 4600000
  height_limit: 5
algo:
  eval_episodes: 10
  reassess_episodes: 5
