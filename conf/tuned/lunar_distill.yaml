# @package _global_
# LunarLander distilled from a PPO teacher: sparse linear trees (a linear softmax policy fitted to
# the teacher scores ~260), varied by adding, dropping and changing terms, every individual within
# complexity 50; a frame budget that the teacher's frames count against (under 5M in all)
evolution:
  mu: 40
  lambda_: 40
  generations: 300
  max_frames: 4600000
  height_limit: 5
  complexity_limit: 50  # (60 before: seed 5 with its own 267.0 teacher gave 264.9 @ 34 at 50, 260.3 @ 40 at 60)
algo:
  init: linear
  linear_terms: [0, 4]
  term_mutation_rate: 0.5
  prescreen: 5      # 200 offspring fitted a generation, the 40 agreeing most with the teacher run
final_validation:  # the pick and 5 more of the Pareto front on 100 paired episodes (~130-190k
  candidates: 6    # frames, counted); the least complex within 10 of the best mean is the pick
  pool: front      # (seed 5 with its own teacher: validated 268.8 @ 46 and 265.1 @ 40, the pick;
  tolerance: 10.0  # 260.3 +- 51.2 on 100 fresh episodes)
